"""MAVLink parsing speed: delfly_hw_bridge's FrameParser vs pymavlink's own parser
(MAVLink.parse_buffer) on the same byte stream, clean and with injected garbage.

The stream is a realistic DelFly mix (ATTITUDE, LOCAL_POSITION_NED, DISTANCE_SENSOR,
HEARTBEAT, DEBUG_FLOAT_ARRAY histograms, ENCAPSULATED_DATA image chunks), fed in 512-byte
reads as a serial or TCP link delivers it. Prints `BENCH <name> <value> <unit>` lines, the
frames each parser recovered, and ratios ours/pymavlink measured in the same run.

    python bench/bench_mavlink.py [--frames 20000]
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'delfly_hw_bridge'))

from delfly_hw_bridge.mavlink.dialect import new_codec  # noqa: E402
from delfly_hw_bridge.mavlink.framing import FrameEncoder, FrameParser  # noqa: E402
from delfly_hw_bridge.mavlink.mapping import encode_histogram  # noqa: E402

READ_SIZE = 512
REPEATS = 3


def build_stream(frames: int, garbage: bool, seed: int = 1) -> bytes:
    """`frames` valid frames; with garbage, 20 junk bytes (biased to start markers) and one
    CRC-corrupted frame after each valid one."""
    rng = random.Random(seed)
    autopilot = FrameEncoder(1, 1)
    camera = FrameEncoder(1, 100)
    name, histogram = encode_histogram('front', 35, [1 / 24] * 24, '0123456789abcdef')
    chunk = bytes(rng.randrange(256) for _ in range(253))
    builders: list[tuple[FrameEncoder, Callable]] = [
        (autopilot, lambda c, i: c.attitude_encode(i, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03)),
        (autopilot, lambda c, i: c.local_position_ned_encode(i, 1.0, 2.0, -1.0, 0.5, 0, 0)),
        (autopilot, lambda c, i: c.distance_sensor_encode(i, 2, 60, 37, 1, 0, 0, 0)),
        (autopilot, lambda c, i: c.heartbeat_encode(16, 8, 0, 0, 4)),
        (camera, lambda c, i: c.debug_float_array_encode(i, name, i % 65536, histogram)),
        (camera, lambda c, i: c.encapsulated_data_encode(i % 65536, chunk)),
    ]
    out = bytearray()
    for i in range(frames):
        encoder, build = builders[i % len(builders)]
        frame = encoder.pack(build(encoder.codec, i))
        out += frame
        if garbage:
            out += bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(20))
            bad = bytearray(frame)
            bad[-1] ^= 0x5A
            out += bad
    out += bytes(300)  # the line keeps going, so a last partial candidate resolves
    return bytes(out)


def run_ours(stream: bytes) -> int:
    parser = FrameParser()
    count = 0
    for start in range(0, len(stream), READ_SIZE):
        count += len(parser.feed(stream[start : start + READ_SIZE]))
    return count


def run_pymavlink(stream: bytes) -> int:
    codec = new_codec(0, 0)
    count = 0
    for start in range(0, len(stream), READ_SIZE):
        for message in codec.parse_buffer(stream[start : start + READ_SIZE]) or ():
            count += message.get_type() != 'BAD_DATA'  # pymavlink reports junk as BAD_DATA
    return count


def best_rate(parse: Callable[[bytes], int], stream: bytes) -> tuple[float, int]:
    """Best of REPEATS runs: (valid frames recovered per second, valid frames recovered)."""
    best = 0.0
    recovered = 0
    for _ in range(REPEATS):
        start = time.perf_counter()
        recovered = parse(stream)
        elapsed = time.perf_counter() - start
        best = max(best, recovered / elapsed if elapsed > 0 else 0.0)
    return best, recovered


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print BENCH lines."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=20000, help='valid frames per stream')
    args = parser.parse_args(argv)
    for label, garbage in (('clean', False), ('garbage', True)):
        stream = build_stream(args.frames, garbage)
        ours, ours_n = best_rate(run_ours, stream)
        theirs, theirs_n = best_rate(run_pymavlink, stream)
        print(f'BENCH mavlink_{label}_stream_bytes {len(stream)} bytes')
        print(f'BENCH mavlink_{label}_frameparser {ours:.0f} frames/s')
        print(f'BENCH mavlink_{label}_pymavlink {theirs:.0f} frames/s')
        for name, rate, n in (('frameparser', ours, ours_n), ('pymavlink', theirs, theirs_n)):
            megabytes = rate / max(n, 1) * len(stream) / 1e6
            print(f'BENCH mavlink_{label}_{name}_throughput {megabytes:.2f} MB/s')
        print(f'BENCH mavlink_{label}_frameparser_recovered {ours_n / args.frames:.4f} fraction')
        print(f'BENCH mavlink_{label}_pymavlink_recovered {theirs_n / args.frames:.4f} fraction')
        ratio = ours / theirs if theirs > 0 else float('inf')
        print(f'BENCH mavlink_{label}_speed_ratio {ratio:.2f} frameparser/pymavlink')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
