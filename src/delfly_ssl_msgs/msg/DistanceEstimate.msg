# The learner's distance estimate for one image region.
string region
float32 distance           # metres; NaN while the learner has no samples
float32 distance_filtered  # metres, low-pass filtered
float32 spread             # metres, spread of the neighbours' labels; NaN if unknown
