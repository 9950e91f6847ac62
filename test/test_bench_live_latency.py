"""The live latency benchmark runs (--quick) and prints its BENCH lines; no timing asserted."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

BENCH = Path(__file__).resolve().parent.parent / 'bench' / 'bench_live_latency.py'
NUMBER = r'(\d+(\.\d+)?|nan)'


def test_quick_run_prints_a_line_per_rate_and_figure():
    result = subprocess.run(
        [
            sys.executable,
            str(BENCH),
            '--quick',
            '--settings',
            'paper',
            '--rates',
            '30',
            '--seconds',
            '2',
            '--domain',
            os.environ['ROS_DOMAIN_ID'],
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    lines = [line for line in result.stdout.splitlines() if line.startswith('BENCH ')]
    names = [line.split()[1] for line in lines]
    assert names == [
        'live_paper_30hz_estimate',
        'live_paper_30hz_cmd_vel',
        'live_paper_30hz_stage_histogram',
        'live_paper_30hz_stage_learner',
    ]
    estimate = re.match(
        rf'BENCH live_paper_30hz_estimate estimated=(\d\.\d{{4}}) of 60 frames '
        rf'p50={NUMBER}ms p90={NUMBER}ms p99={NUMBER}ms max={NUMBER}ms '
        rf'images=\d\.\d{{4}} histograms=\d\.\d{{4}} '
        rf'near_collisions=\d+ samples=\d+/500 load={NUMBER}$',
        lines[0],
    )
    assert estimate, lines[0]
    assert float(estimate.group(1)) > 0  # estimates came back through the graph
    assert re.search(rf'p50={NUMBER}ms .* of \d+$', lines[1]), lines[1]
