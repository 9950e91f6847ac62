cmake_minimum_required(VERSION 3.16)
project(delfly_ssl_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  msg/TextonHistogram.msg
  msg/TextonHistogramArray.msg
  msg/TextonDictionary.msg
  msg/DistanceEstimate.msg
  msg/DistanceEstimateArray.msg
  msg/NearCollision.msg
  msg/LearnerStatus.msg
  srv/SaveModel.srv
  srv/LoadModel.srv
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
