# Parameters of the histogram node (delfly_ssl_learner histogram_node).
# Use: histogram_node --ros-args --params-file histogram.yaml
/**/histogram:
  ros__parameters:
    dictionary_mode: in_flight    # in_flight: the dictionary is learned from this room's first
                                  # seconds of flight (or reused from this vehicle's last flight);
                                  # file: dictionary_file below
    dictionary_file: ''           # file mode; empty: share/delfly_ssl_learner/config/
                                  # textons_default.json (the defaults' R and normalisation,
                                  # learned in the simulated room)
    dictionary_directory: ~/.local/share/delfly_ssl/models  # in_flight: saved as
                                  # <this>/<namespace or default>/textons_in_flight.json
    relearn_dictionary: false     # in_flight: learn anew even when this vehicle saved one
    in_flight_seconds: 30.0       # in_flight: seconds of image stamps to collect patches from
    in_flight_textons: 48         # in_flight: R (the paper's 24: the preset below)
    in_flight_method: kmeans      # in_flight: kmeans | competitive (winner-take-all, on board)
    in_flight_patches_per_frame: 100
    normalisation: none           # patches before texton learning and matching: none (the
                                  # paper's raw RGB) | patch_gain | patch_contrast | grey_world |
                                  # grey_world_patch_gain | white_balance (a flight's first 30 s,
                                  # then held) | white_balance_patch_gain | frame_gain (one gain
                                  # per image) | frame_gain_balance (and a colour balance that
                                  # follows the light, 2 min) | running_balance |
                                  # running_balance_patch_gain (the dictionary records it;
                                  # docs/defaults.md)
    regions: [full, front, left]  # the camera is yawed 15 deg left: front = right part
    front_split: 0.5              # fraction of the width where left ends and front begins
    grid_columns: 20              # 20 x 14 = 280 patches per region off board (docs/defaults.md);
    grid_rows: 14                 # the paper's and the camera board's N = 10 x 7 = 70
    sampling: grid                # grid | random
    seed: 0                       # random sampling and the in-flight dictionary's patches
    blur_sigma: 0.0               # px, Gaussian pre-smoothing before matching; 0: none (measured:
                                  # no gain, image noise is not what limits r, docs/results.md)
    announce_period: 5.0          # s between repeats of the latched dictionary (0: once)
    lockstep: false               # the simulator's lockstep (docs/lockstep.md; tools/fly)
    diagnostics_period: 1.0
# The paper's settings (tools/fly --paper-defaults; docs/defaults.md says why the defaults
# above depart from them), to paste over the values above:
#   in_flight_textons: 24
#   normalisation: none
#   grid_columns: 10
#   grid_rows: 7
