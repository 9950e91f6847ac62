"""Self-supervised monocular distance learning: texton histograms, retrograde labels, k-NN and Widrow-Hoff learners (a ROS-free core) and the histogram, proximity, learner and avoidance nodes."""
