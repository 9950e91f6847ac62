"""Write docs/foxglove_layout.json, the Foxglove layout of the live view and the recorded bags.

Made with foxglove-sdk's layout types, so its panel configuration follows the schema Foxglove
reads. The panels read the graph's own ROS topics wherever they can (image, estimates, ground
truth, correlation, near collisions, controller mode, odometry), and those are in the recorded
MCAP too, so one layout opens both; the view's additions (camera/annotations, view/scene,
view/events) fill in the same panels when live. test_view_layout.py checks the file is current.

    python tools/make_foxglove_layout.py [--check]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

OUTPUT = Path(__file__).resolve().parents[1] / 'docs' / 'foxglove_layout.json'

ESTIMATE = '/distance/estimates.estimates[:]{{region=="{}"}}.distance_filtered'
MODE = '/diagnostics.status[:]{name=="avoidance"}.values[:]{key=="mode"}.value'

# Topics the layout reads, for the test: (topic, also in the recorded MCAP)
TOPICS = {
    '/camera/image_raw': True,
    '/camera/annotations': False,
    '/distance/estimates': True,
    '/ground_truth/range': True,
    '/learner/status': True,
    '/near_collision': True,
    '/diagnostics': True,
    '/odom': True,
    '/view/scene': False,
    '/view/events': False,
}


def _series(value: str, label: str, colour: str, **extra: object) -> fl.PlotSeries:
    return fl.PlotSeries(
        value=value, label=label, color=colour, timestamp_method='headerStamp', **extra
    )


def layout() -> fl.Layout:
    image = fl.ImagePanel(
        title='camera: front/left split and estimates',
        config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(
                image_topic='/camera/image_raw',
                annotations={'/camera/annotations': fl.ImageAnnotationSettings(visible=True)},
                synchronize=False,
            )
        ),
    )
    distances = fl.PlotPanel(
        title='estimates vs ground truth (m)',
        config=fl.PlotConfig(
            paths=[
                _series(ESTIMATE.format('front'), 'front estimate', '#1aa6ff'),
                _series(ESTIMATE.format('left'), 'left estimate', '#ff9a1a'),
                _series('/ground_truth/range.range', 'ground truth (front)', '#f0f0f0'),
                _series(
                    '/near_collision.trigger_distance',
                    'near collision',
                    '#ff3b30',
                    show_line=False,
                ),
            ],
            min_y_value=0.0,
            max_y_value=4.0,
            show_legend=True,
            following_view_width=90.0,
        ),
    )
    correlation = fl.PlotPanel(
        title='running correlation r (learner/status)',
        config=fl.PlotConfig(
            paths=[_series('/learner/status.correlation', 'r', '#6fdc8c')],
            min_y_value=-1.0,
            max_y_value=1.0,
            following_view_width=300.0,
        ),
    )
    mode = fl.StateTransitionsPanel(
        title='controller mode',
        config=fl.StateTransitionsConfig(
            paths=[fl.StateTransitionsSeries(value=MODE, label='avoidance mode')]
        ),
    )
    scene = fl.ThreeDeePanel(
        title='room, trajectory, estimate rays, near collisions',
        config=fl.ThreeDeeConfig(
            follow_tf='odom',
            topics={
                '/view/scene': fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                '/odom': fl.BaseRendererPoseTopicSettings(visible=True, type='arrow'),
            },
        ),
    )
    events = fl.LogPanel(
        title='events: near collisions, controller mode',
        config=fl.LogConfig(topic_to_render='/view/events'),
    )

    def split(direction: str, *items: tuple[float, object]) -> fl.SplitContainer:
        return fl.SplitContainer(
            direction=direction,
            items=[fl.SplitItem(proportion=p, content=c) for p, c in items],
        )

    return fl.Layout(
        content=split(
            'row',
            (1.0, split('column', (1.3, image), (1.0, scene))),
            (
                1.3,
                split('column', (1.2, distances), (0.8, correlation), (0.4, mode), (0.6, events)),
            ),
        )
    )


def layout_json() -> str:
    """The layout as written to the file (indented, so reviews see what changed)."""
    return json.dumps(json.loads(layout().to_json()), indent=2, sort_keys=True) + '\n'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--check', action='store_true', help='exit 1 if the file is stale')
    args = parser.parse_args(argv)
    text = layout_json()
    if args.check:
        current = OUTPUT.read_text() if OUTPUT.exists() else ''
        if current != text:
            print(f'{OUTPUT} is stale: run python tools/make_foxglove_layout.py', file=sys.stderr)
            return 1
        return 0
    OUTPUT.write_text(text)
    print(f'wrote {OUTPUT}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
