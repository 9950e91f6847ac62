# One image region's texton histogram.
string region              # "full", "front", "left", ...
uint32 num_patches         # patches matched
float32[] bins             # texton frequencies, sum 1, length R
