"""Learn the shipped default texton dictionary from frames of the default simulated room.

The learner package ships `config/textons_default.json` so that the graph works out of the
box in the simulator; it is learned here, deterministically, from a 60 s autopilot flight
(every third frame) with a seed unrelated to the flights the tests and the main job fly.
It has 48 textons, twice the paper's R = 24: with 24, the low-contrast brick wall of the
simulated room fell almost entirely into one texton at every distance, so a quarter of the
approaches carried no distance information (docs/results.md):

    source env.sh && python tools/make_default_dictionary.py

For a real room, learn a dictionary from its own images instead:
`delfly run delfly_ssl_learner learn_textons IMAGES... -o room.json`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from delfly_sim_bridge.sim.simulator import Simulator
from delfly_ssl_learner.core import learn_dictionary, save_dictionary

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUTPUT = REPO / 'src/delfly_ssl_learner/config/textons_default.json'


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument('--seed', type=int, default=99, help='simulator seed of the flight')
    parser.add_argument('--duration', type=float, default=60.0, help='seconds of flight')
    parser.add_argument('--num-textons', type=int, default=48, help='R, textons (48)')
    args = parser.parse_args()
    simulator = Simulator(seed=args.seed)
    frames = [simulator.step().image for _ in range(int(args.duration * 10))]
    dictionary = learn_dictionary(
        frames[::3], num_textons=args.num_textons, seed=0, progress=print
    )
    save_dictionary(dictionary, args.output)
    print(f'wrote {args.output} (dictionary_id {dictionary.dictionary_id})')


if __name__ == '__main__':
    main()
