"""Learn the shipped texton dictionaries from frames of the default simulated room.

The learner package ships them, learned here deterministically from a 60 s autopilot flight
(every third frame) with a seed unrelated to the flights the tests and the main job fly:

- `config/textons_default.json`: the defaults' R (48) and patch normalisation
  (core.textons.DEFAULT_NORMALISATION, docs/defaults.md); what the histogram node loads in
  file mode when no `dictionary_file` is given.
- `config/textons_paper_r24.json`: R = 24 raw RGB textons, the paper's and the camera
  board's (the emulated board's dictionary, the --paper-defaults preset's).
- `config/textons_sim_r48.json` (not remade here): the hand-made 48 raw textons with which
  the simulated room's operating point was first measured (docs/results.md).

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
from delfly_ssl_learner.core.textons import (
    DEFAULT_NORMALISATION,
    DEFAULT_NUM_TEXTONS,
    PAPER_NUM_TEXTONS,
)

CONFIG = Path(__file__).resolve().parents[1] / 'src/delfly_ssl_learner/config'
# file: (R, normalisation)
DICTIONARIES = {
    'textons_default.json': (DEFAULT_NUM_TEXTONS, DEFAULT_NORMALISATION),
    'textons_paper_r24.json': (PAPER_NUM_TEXTONS, 'none'),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--config', type=Path, default=CONFIG, help='folder to write into')
    parser.add_argument('--seed', type=int, default=99, help='simulator seed of the flight')
    parser.add_argument('--duration', type=float, default=60.0, help='seconds of flight')
    args = parser.parse_args()
    simulator = Simulator(seed=args.seed)
    frames = [simulator.step().image for _ in range(int(args.duration * 10))]
    for name, (num_textons, normalisation) in DICTIONARIES.items():
        dictionary = learn_dictionary(
            frames[::3],
            num_textons=num_textons,
            seed=0,
            progress=print,
            normalisation=normalisation,
        )
        save_dictionary(dictionary, args.config / name)
        print(
            f'wrote {args.config / name} (R = {num_textons}, {normalisation}, '
            f'id {dictionary.dictionary_id})'
        )


if __name__ == '__main__':
    main()
