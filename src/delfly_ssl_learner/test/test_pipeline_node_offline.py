"""Offline and live cannot drift apart: one short flight through the learner node over real
DDS and through core.offline.run_sequence gives the same estimates, frame by frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from delfly_ssl_learner.core.offline import run_sequence
from sensor_msgs.msg import Range
from test_learning_nodes import (
    DICTIONARY,
    NUM_BINS,
    LearnerHarness,
    histogram_array,
    scene_bins,
)

from delfly_ssl_msgs.msg import NearCollision

pytestmark = pytest.mark.unit

APPROACHES, FRAMES = 3, 25


def flight() -> tuple[list[tuple[float, float]], list[float]]:
    """(stamp, distance) of every frame of three straight approaches and a last look
    round, and the stamps of the near collisions that end the approaches."""
    frames, triggers = [], []
    for approach in range(APPROACHES):
        first = 1.0 + 5.0 * approach
        for index in range(FRAMES):
            frames.append((first + 0.1 * index, 0.5 + 0.055 * (FRAMES - 1 - index)))
        triggers.append(frames[-1][0])
    frames += [(20.0 + 0.1 * index, 0.6 + 0.1 * index) for index in range(10)]
    return frames, triggers


def test_the_node_and_the_offline_path_give_the_same_estimates(context, tmp_path) -> None:
    frames, triggers = flight()
    harness = LearnerHarness(context, tmp_path, autosave=False)
    try:
        for stamp, distance in frames:
            count = len(harness.estimates)
            msg = histogram_array(stamp, scene_bins(distance))
            harness.histograms.publish(msg)
            truth = Range(range=float(distance), min_range=0.0, max_range=10.0)
            truth.header.stamp = msg.header.stamp
            harness.truth.publish(truth)
            assert harness.spin_until(lambda c=count: len(harness.estimates) > c)
            if stamp in triggers:
                collision = NearCollision(trigger_distance=0.5, speed=0.55)
                collision.header.stamp = msg.header.stamp
                labelled = harness.node.session.online.labelled_total
                harness.near.publish(collision)
                assert harness.spin_until(
                    lambda n=labelled: harness.node.session.online.labelled_total > n
                )
        live = harness.estimates
        node_labelled = harness.node.session.online.labelled_total
    finally:
        harness.close()

    # The same flight offline: the stamps and float32 bins the node received, and REP-117
    # proximity readings (the distance within the 1 m range, +inf beyond) that fire the
    # trigger at the near collisions' stamps, each at the end of an approach.
    stamps = [msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 for msg in live]
    assert len(stamps) == len(frames)
    offline_frames = [
        (stamp, {r: np.float32(b).astype(np.float64) for r, b in scene_bins(d).items()})
        for stamp, (_, d) in zip(stamps, frames, strict=True)
    ]
    fired = {stamps[[s for s, _ in frames].index(t)] for t in triggers}
    proximity = [
        (stamp, 0.5 if stamp in fired else d if d <= 1.0 else math.inf, 0.02, 1.0)
        for stamp, (_, d) in zip(stamps, frames, strict=True)
    ]
    run = run_sequence(
        offline_frames,
        proximity=proximity,
        ground_truth=[(s, d) for s, (_, d) in zip(stamps, frames, strict=True)],
        learners=('knn_clustered',),
        dictionary_id=DICTIONARY,
    )['knn_clustered']
    assert run.near_collisions == APPROACHES and run.labelled_total == node_labelled
    np.testing.assert_allclose(run.stamps, stamps)
    for region in ('front', 'left'):
        for field, offline in (('distance', run.estimates), ('distance_filtered', run.filtered)):
            node_values = [
                next(getattr(e, field) for e in msg.estimates if e.region == region)
                for msg in live
            ]
            # Untrained frames are NaN in both; the trained ones agree to float32.
            np.testing.assert_allclose(node_values, offline[region], rtol=1e-6, atol=1e-6)
    assert np.isfinite(run.estimates['front'][-10:]).all()  # the last look was estimated


def test_the_node_counts_every_refused_frame_under_the_pipelines_reason(context, tmp_path):
    harness = LearnerHarness(context, tmp_path, autosave=False)
    try:
        harness.fly_approach(0.0, 1.0)
        bad = {
            'wrong_length': {'front': [0.5] * 2, 'left': [0.5] * 2},
            'not_finite': {**scene_bins(1.0), 'front': [math.nan] * NUM_BINS},
            'not_normalised': {**scene_bins(1.0), 'left': [1.0] * NUM_BINS},
            'missing_region': {'left': scene_bins(1.0)['left']},
        }
        for index, bins in enumerate(bad.values()):
            harness.histograms.publish(histogram_array(10.0 + 0.1 * index, bins))
        harness.histograms.publish(histogram_array(10.5, scene_bins(1.0), 'another'))
        node = harness.node
        assert harness.spin_until(lambda: node.rejections.total >= 5)
        harness.spin_for(0.1)
        assert node.rejections.counts == {**dict.fromkeys(bad, 1), 'wrong_dictionary': 1}
        counters = node.session.online.counters
        assert [getattr(counters, name) for name in bad] == [1, 1, 1, 1]
    finally:
        harness.close()
