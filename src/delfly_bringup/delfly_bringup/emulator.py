"""The DelFly emulator's process: delfly_hw_bridge's vehicle side of the MAVLink link flying
delfly_sim_bridge's textured-room simulator (`delfly_emulator --link udpin:127.0.0.1:14555`).

It lives here, where both packages are below, so the hw bridge itself needs no simulator: its
emulator takes any vehicle model, and this one is the simulator.
"""

from __future__ import annotations

from typing import Any

from delfly_hw_bridge.emulator import VehicleFrame, argument_parser, run
from delfly_sim_bridge.sim import SimConfig, Simulator


class SimulatorVehicle:
    """Adapts delfly_sim_bridge's Simulator to the emulator's VehicleModel protocol."""

    def __init__(self, seed: int = 0, **config: Any) -> None:  # SimConfig's fields, checked there
        self.simulator = Simulator(SimConfig(**config), seed=seed)

    def step(self, dt: float, command: tuple[float, float] | None) -> VehicleFrame:
        """One simulator step, rendered."""
        return self.simulator.step(dt, command)


def main(argv: list[str] | None = None) -> int:
    """Run the emulator as a plain process, flying the simulator."""
    parser = argument_parser(__doc__.split('\n')[0])
    parser.add_argument('--seed', type=int, default=0, help='simulator seed')
    args = parser.parse_args(argv)
    return run(args, SimulatorVehicle(seed=args.seed))


if __name__ == '__main__':
    raise SystemExit(main())
