"""Learn the shipped texton dictionaries from frames of the default simulated room.

The learner package ships two, learned here deterministically from a 60 s autopilot flight
(every third frame) with a seed unrelated to the flights the tests and the main job fly:

- `config/textons_default.json`: R = 24, the paper's; what the histogram node loads when no
  `dictionary_file` is given.
- `config/textons_sim_r48.json`: R = 48, with which the simulated room's operating point
  was first measured (docs/results.md): with 24 textons the low-contrast brick wall of the
  room falls almost entirely into one texton at every distance, so a quarter of the
  approaches carry no distance information. The operating point now learns its 48 textons
  in flight (experiments/operating_point.py); the file stays selectable.

    source env.sh && python tools/make_default_dictionary.py

For a real room the histogram node learns the dictionary in flight by default; to make a
file from its images or a recorded flight instead:
`delfly run delfly_bringup learn_textons IMAGES_OR_BAG... -o room.json`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from delfly_sim_bridge.sim.simulator import Simulator
from delfly_ssl_learner.core import learn_dictionary, save_dictionary

CONFIG = Path(__file__).resolve().parents[1] / 'src/delfly_ssl_learner/config'
DICTIONARIES = {'textons_default.json': 24, 'textons_sim_r48.json': 48}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--config', type=Path, default=CONFIG, help='folder to write into')
    parser.add_argument('--seed', type=int, default=99, help='simulator seed of the flight')
    parser.add_argument('--duration', type=float, default=60.0, help='seconds of flight')
    args = parser.parse_args()
    simulator = Simulator(seed=args.seed)
    frames = [simulator.step().image for _ in range(int(args.duration * 10))]
    for name, num_textons in DICTIONARIES.items():
        dictionary = learn_dictionary(frames[::3], num_textons=num_textons, seed=0, progress=print)
        save_dictionary(dictionary, args.config / name)
        print(f'wrote {args.config / name} (R = {num_textons}, id {dictionary.dictionary_id})')


if __name__ == '__main__':
    main()
