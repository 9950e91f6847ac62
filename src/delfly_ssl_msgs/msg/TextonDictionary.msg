# TextonDictionary.msg — the texton dictionary that histograms are made with.
# Published latched (reliable, transient local, depth 1) on `textons/dictionary` by the
# histogram node once its dictionary is fixed (loaded from a file, or learned in flight from
# the first seconds of images and then frozen). The learner takes the dictionary it expects
# from here (or from its configuration), never from whichever histogram arrives first, and
# a recorded flight carries the dictionary its histograms need.
std_msgs/Header header     # when the dictionary was fixed
string dictionary_id       # fingerprint, as in TextonHistogramArray.dictionary_id
string method              # competitive | kmeans (how the textons were learned)
string source              # in_flight, or the file it was loaded from
uint32 num_textons         # R
uint32 patch_size          # p: each texton is p × p RGB pixels
float32[] textons          # R × p × p × 3 values in 0..255, row-major (texton, y, x, channel)
