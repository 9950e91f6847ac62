# The proximity sensor saw an obstacle within its trigger distance.
std_msgs/Header header     # when the proximity sensor fired
float32 trigger_distance   # metres
float32 speed              # m/s used for labelling
