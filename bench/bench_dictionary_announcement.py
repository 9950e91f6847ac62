"""What one `textons/dictionary` announcement costs the learner (issue 20): a dictionary of
2,000,000 textons of 2 x 2 pixels (a 96 MB message, self-consistent) against the ordinary
24 textons of 5 x 5, each sent to a learner process of its own (the installed learner_node,
its own model folder, this bench's ROS domain), one after the other.

Figures per case: the learner's peak resident memory (VmHWM, MB) and the CPU seconds it
spent (utime + stime) from just before the announcement until `--settle` s after it, and
what the learner made of it (the dictionary it expects, its rejection counts, from its
diagnostics). The ordinary announcement is the baseline of the same run.

    source env.sh && python bench/bench_dictionary_announcement.py [--textons 2000000]
"""

from __future__ import annotations

import argparse
import array
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ['ROS_DOMAIN_ID'] = str(100 + os.getpid() % 50)

import numpy as np  # noqa: E402
from delfly_runtime.qos import DIAGNOSTICS, DICTIONARY  # noqa: E402
from delfly_ssl_learner.core.textons import TextonDictionary as CoreDictionary  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from graph_helpers import Probe, RunningGraph, diagnostic_values  # noqa: E402

from delfly_ssl_msgs.msg import TextonDictionary  # noqa: E402

CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def peak_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmHWM:'):
            return int(line.split()[1]) / 1024
    return float('nan')


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime


def announcement(count: int, size: int) -> TextonDictionary:
    """A self-consistent announcement of `count` textons of `size` x `size` pixels."""
    textons = np.random.default_rng(count).integers(0, 256, (count, size, size, 3))
    dictionary = CoreDictionary(textons.astype(np.float32))
    msg = TextonDictionary(
        dictionary_id=dictionary.dictionary_id,
        method='kmeans',
        source='bench',
        num_textons=count,
        patch_size=size,
    )
    msg.textons = array.array('f', dictionary.textons.astype(np.float32).tobytes())
    return msg


def one_case(name: str, msg: TextonDictionary, settle: float, folder: Path) -> dict:
    processes = [
        {
            'name': 'learner',
            'package': 'delfly_ssl_learner',
            'executable': 'learner_node',
            'parameters': {
                'model_directory': str(folder / 'models'),
                'diagnostics_period': 0.5,
            },
        }
    ]
    probe = Probe(f'bench_{name}')
    diagnostics = probe.collect(DiagnosticArray, 'diagnostics', DIAGNOSTICS)
    publisher = probe.node.create_publisher(TextonDictionary, 'textons/dictionary', DICTIONARY)
    try:
        with RunningGraph(processes, folder / 'logs') as graph:
            assert probe.spin_until(lambda: publisher.get_subscription_count() > 0, 60)
            assert probe.spin_until(lambda: bool(diagnostics), 30), graph.log()
            pid = graph.pid('learner')
            probe.spin_for(1.0)
            before_peak, before_cpu = peak_mb(pid), cpu_seconds(pid)
            publisher.publish(msg)
            probe.spin_for(settle)
            values = diagnostic_values(diagnostics[-1]).get('learner', {})
            return {
                'case': name,
                'bytes': len(msg.textons) * 4,
                'peak before (MB)': before_peak,
                'peak after (MB)': peak_mb(pid),
                'cpu (s)': cpu_seconds(pid) - before_cpu,
                'expects': values.get('expected_dictionary', '?'),
                'rejected': values.get('rejected', '?'),
                'alive': graph.alive('learner'),
            }
    finally:
        probe.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--textons', type=int, default=2_000_000, help='of the large one')
    parser.add_argument('--size', type=int, default=2, help="the large one's patch size")
    parser.add_argument('--settle', type=float, default=30.0, help='s after the announcement')
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_announce_') as tmp:
        for name, (count, size) in (
            ('24 textons of 5x5', (24, 5)),
            (f'{args.textons} textons of {args.size}x{args.size}', (args.textons, args.size)),
        ):
            msg = announcement(count, size)
            rows.append(one_case(name.split()[0], msg, args.settle, Path(tmp) / name[:4]))
            rows[-1]['case'] = name
    print(f'load average {os.getloadavg()[0]:.1f}, settle {args.settle:g} s')
    header = list(rows[0])
    print(' | '.join(header))
    for row in rows:
        print(' | '.join(f'{v:.1f}' if isinstance(v, float) else str(v) for v in row.values()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
