# The learner's estimates for all regions of one image.
std_msgs/Header header     # stamp of the image the estimates belong to
string learner             # knn_clustered | knn | knn_fifo | widrow_hoff
uint32 training_samples
DistanceEstimate[] estimates
