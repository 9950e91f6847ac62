# Parameters of the histogram node (delfly_ssl_learner histogram_node).
# Use: histogram_node --ros-args --params-file histogram.yaml
/**/histogram:
  ros__parameters:
    dictionary_file: ''           # empty: share/delfly_ssl_learner/config/textons_default.json
                                  # (R = 24, the paper's); textons_sim_r48.json: R = 48
    regions: [full, front, left]  # the camera is yawed 15 deg left: front = right part
    front_split: 0.5              # fraction of the width where left ends and front begins
    grid_columns: 10              # 10 x 7 = 70 patches per region, the paper's N (on board);
    grid_rows: 7                  # 20 x 14 raises r by 0.03-0.09 off board (docs/results.md)
    sampling: grid                # grid | random
    seed: 0
    blur_sigma: 0.0               # px, Gaussian pre-smoothing before matching; 0: none (measured:
                                  # no gain, image noise is not what limits r, docs/results.md)
    diagnostics_period: 1.0
