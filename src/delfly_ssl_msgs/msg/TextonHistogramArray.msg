# All regions of one image.
std_msgs/Header header     # stamp and frame of the source image
string dictionary_id       # fingerprint of the texton dictionary used
TextonHistogram[] histograms
