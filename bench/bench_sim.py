"""Simulator speed at 128x96: frames per second, vs real time (10 Hz) and vs a per-pixel
scalar ray caster (the naive baseline) measured in the same run.

    python bench/bench_sim.py
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'delfly_sim_bridge'))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'delfly_runtime'))

from delfly_sim_bridge.sim import SimConfig, Simulator  # noqa: E402
from delfly_sim_bridge.sim.render import camera_rotation, ray_box_hit  # noqa: E402

FRAMES = 1000


def scalar_frame(sim: Simulator) -> None:
    """Baseline: one Python ray cast per pixel (geometry only, no texture lookup)."""
    renderer = sim.renderer
    rotation = camera_rotation(sim.yaw + 0.26)
    size = tuple(renderer.size)
    for ray in renderer.camera_rays:
        ray_box_hit((sim.x, sim.y, sim.z), tuple(rotation @ ray), size)


def main() -> None:
    for label, config in (
        ('plain', SimConfig()),
        (
            'disturbed',
            SimConfig(
                altitude_std=0.1, heading_noise_std=0.05, vibration_std_deg=1.0, image_noise_std=4
            ),
        ),
    ):
        sim = Simulator(config, seed=1)
        sim.step()
        start = time.perf_counter()
        for _ in range(FRAMES):
            sim.step()
        fps = FRAMES / (time.perf_counter() - start)
        print(f'BENCH sim_fps_128x96_{label} {fps:.0f} frames/s')
        print(f'BENCH sim_realtime_factor_{label} {fps / config.frame_rate:.0f} x')
        print(f'BENCH sim_600s_flight_{label} {6000 / fps:.1f} s')
    sim = Simulator(SimConfig(), seed=1)
    start = time.perf_counter()
    scalar_frame(sim)
    scalar_fps = 1.0 / (time.perf_counter() - start)
    print(f'BENCH sim_scalar_baseline_fps {scalar_fps:.2f} frames/s')
    print(f'BENCH sim_vectorised_vs_scalar {fps / scalar_fps:.0f} x')


if __name__ == '__main__':
    main()
