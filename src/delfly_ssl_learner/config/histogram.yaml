# Parameters of the histogram node (delfly_ssl_learner histogram_node).
# Use: histogram_node --ros-args --params-file histogram.yaml
/**/histogram:
  ros__parameters:
    dictionary_file: ''           # empty: share/delfly_ssl_learner/config/textons_default.json
    regions: [full, front, left]  # the camera is yawed 15 deg left: front = right part
    front_split: 0.5              # fraction of the width where left ends and front begins
    grid_columns: 10              # 10 x 7 = 70 patches per region, as on board
    grid_rows: 7
    sampling: grid                # grid | random
    seed: 0
    diagnostics_period: 1.0
