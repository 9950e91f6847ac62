"""Each learner on data with a known relation; the clustered store's bound and merge rule."""

import math

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    ClusteredStore,
    KnnClusteredLearner,
    KnnFifoLearner,
    KnnLearner,
    LearnerError,
    WidrowHoffLearner,
    make_learner,
    pearson,
)
from delfly_ssl_learner.core.errors import ConfigurationError


def training_set(scene, count, seed=0):
    rng = np.random.default_rng(seed)
    distances = rng.uniform(0.5, 4.0, count)
    return np.array([scene.histogram(d) for d in distances]), distances


@pytest.mark.parametrize('kind', ['knn', 'knn_fifo', 'knn_clustered'])
def test_knn_learners_recover_distance(scene, kind):
    histograms, distances = training_set(scene, 800)
    learner = make_learner(kind, 24)
    learner.learn(histograms, distances)
    test_h, test_d = training_set(scene, 200, seed=9)
    estimates, spreads = learner.estimate_many(test_h)
    assert pearson(estimates, test_d) > 0.95
    assert np.mean(np.abs(estimates - test_d)) < 0.25
    assert np.all(spreads >= 0)
    single = learner.estimate(test_h[0])
    assert single.distance == pytest.approx(estimates[0])
    assert single.spread == pytest.approx(spreads[0])


def test_widrow_hoff_learns_a_linear_relation_with_the_paper_rule(scene):
    learner = WidrowHoffLearner(24, learning_rate=0.05)
    assert math.isnan(learner.estimate(scene.histogram(1.0)).distance)
    histograms, distances = training_set(scene, 3000)
    learner.learn(histograms, distances)
    test_h, test_d = training_set(scene, 200, seed=9)
    estimates, _ = learner.estimate_many(test_h)
    assert pearson(estimates, test_d) > 0.9
    # One step by hand: W += 2αe·p, b += 2αe.
    manual = WidrowHoffLearner(3, learning_rate=0.05)
    manual.learn(np.array([[0.5, 0.5, 0.0]]), np.array([2.0]))
    np.testing.assert_allclose(manual.weights, [0.1, 0.1, 0.0])
    assert manual.bias == pytest.approx(0.2)
    assert manual.estimate(np.array([0.5, 0.5, 0.0])).spread == pytest.approx(2.0)


def test_knn_estimate_is_mean_and_spread_is_std_of_k_nearest():
    learner = KnnLearner(2, k=3)
    points = np.array([[0.0, 1.0], [0.1, 0.9], [0.2, 0.8], [1.0, 0.0], [0.9, 0.1]])
    learner.learn(points, np.array([1.0, 2.0, 3.0, 10.0, 20.0]))
    estimate = learner.estimate(np.array([0.05, 0.95]))
    assert estimate.distance == pytest.approx(2.0)
    assert estimate.spread == pytest.approx(np.std([1.0, 2.0, 3.0]))
    few = KnnLearner(2, k=5)
    few.learn(points[:2], np.array([1.0, 3.0]))
    assert few.estimate(np.array([0.0, 1.0])).distance == pytest.approx(2.0)  # uses all
    assert math.isnan(KnnLearner(2).estimate(np.array([0.0, 1.0])).distance)


def test_fifo_keeps_only_the_most_recent():
    learner = KnnFifoLearner(1, k=1, capacity=500)
    for start in range(0, 600, 64):
        values = np.arange(start, min(start + 64, 600), dtype=float)
        learner.learn(values[:, None], values)
    assert learner.training_samples == 500
    np.testing.assert_array_equal(np.sort(learner.state()['labels']), np.arange(100, 600))
    np.testing.assert_array_equal(learner.state()['labels'], np.arange(100, 600))  # oldest first
    assert learner.estimate(np.array([50.0])).distance == 100.0  # 50 was dropped


def test_clustered_store_stays_bounded_and_merges_the_closest_pair():
    store = ClusteredStore(2, capacity=4, label_weight=0.0, merge='plain')  # the paper's rule
    store.insert_batch(
        np.array([[0.0, 0.0], [1.0, 0.0], [1.1, 0.0], [5.0, 0.0]]),
        np.array([1.0, 2.0, 4.0, 8.0]),
    )
    assert store.count == 4 and store.merges == 0
    store.insert(np.array([9.0, 0.0]), 16.0)
    assert store.count == 4 and store.merges == 1
    stored = sorted(zip(store.points[:4, 0].round(6), store.labels[:4], strict=True))
    # 1.0 and 1.1 were the most similar: replaced by their averages.
    assert stored == [(0.0, 1.0), (1.05, 3.0), (5.0, 8.0), (9.0, 16.0)]
    assert sorted(store.weights[:4]) == [1, 1, 1, 2]


def brute_force_insert(
    points, labels, new_points, new_labels, capacity, weights=None, merge='plain', label_weight=0.0
):
    """Greedy disjoint closest pairs by full pair search (the firmware's way), with the pair
    cost and mean of each merge rule."""
    points = np.vstack([points, new_points])
    labels = np.concatenate([labels, new_labels])
    n = len(labels)
    weights = np.concatenate([np.ones(n - len(new_labels)) if weights is None else weights,
                              np.ones(len(new_labels))])  # fmt: skip
    used = np.zeros(n, dtype=bool)
    pairs = []
    dists = ((points[:, None] - points[None]) ** 2).sum(-1)
    dists += (label_weight * (labels[:, None] - labels[None])) ** 2
    if merge == 'ward':
        dists *= weights[:, None] * weights[None] / (weights[:, None] + weights[None])
    dists[np.tril_indices(n)] = np.inf
    for _ in range(max(n - capacity, 0)):
        masked = dists.copy()
        masked[used, :] = np.inf
        masked[:, used] = np.inf
        i, j = np.unravel_index(np.argmin(masked), masked.shape)
        used[i] = used[j] = True
        pairs.append((i, j))
    dropped = np.zeros(n, dtype=bool)
    for i, j in pairs:
        share = 0.5 if merge == 'plain' else weights[i] / (weights[i] + weights[j])
        points[i] = share * points[i] + (1 - share) * points[j]
        labels[i] = share * labels[i] + (1 - share) * labels[j]
        weights[i] += weights[j]
        dropped[j] = True
    return points[~dropped], labels[~dropped], weights[~dropped]


@pytest.mark.parametrize(
    ('merge', 'label_weight'), [('plain', 0.0), ('weighted', 0.0), ('ward', 0.0), ('ward', 0.7)]
)
def test_incremental_store_equals_full_pair_search_and_keeps_its_invariant(merge, label_weight):
    rng = np.random.default_rng(3)
    for _ in range(12):
        capacity = int(rng.integers(2, 30))
        store = ClusteredStore(4, capacity, label_weight=label_weight, merge=merge)
        points, labels, weights = np.empty((0, 4)), np.empty(0), np.empty(0)
        for _ in range(6):
            size = int(rng.integers(1, capacity + 1))
            new_points, new_labels = rng.random((size, 4)), rng.random(size)
            store.insert_batch(new_points, new_labels)
            points, labels, weights = brute_force_insert(
                points, labels, new_points, new_labels, capacity, weights, merge, label_weight
            )
            n = store.count
            assert n == len(labels) <= capacity
            np.testing.assert_allclose(store.points[:n], points)
            np.testing.assert_allclose(store.labels[:n], labels)
            np.testing.assert_allclose(store.weights[:n], weights)
            if n > 1:
                dists = ((store.points[:n, None] - store.points[None, :n]) ** 2).sum(-1)
                dists += (label_weight * (labels[:, None] - labels[None])) ** 2
                if merge == 'ward':
                    dists *= weights[:, None] * weights[None] / (weights[:, None] + weights[None])
                np.fill_diagonal(dists, np.inf)
                np.testing.assert_allclose(store.nn_dist[:n], dists.min(axis=1), atol=1e-12)


@pytest.mark.parametrize(
    ('merge', 'expected'),
    [
        ('plain', [2.0, 4.0, 6.0]),  # the cluster swallowed 3 m and its label moved half-way
        ('weighted', [13 / 11, 4.0, 6.0]),  # the same pair, averaged by what each stands for
        ('ward', [1.0, 3.5, 6.0]),  # the two single samples merge: the least error added
    ],
)
def test_merge_rules_choose_and_average_pairs_as_documented(merge, expected):
    learner = KnnClusteredLearner(1, k=1, capacity=3, label_weight=0.0, merge=merge)
    learner.load_state(
        {
            'points': np.array([[0.0], [0.3], [0.65]]),
            'labels': np.array([1.0, 3.0, 4.0]),
            'weights': np.array([10.0, 1.0, 1.0]),  # the first point stands for 10 samples
        }
    )
    learner.learn(np.array([[1.5]]), np.array([6.0]))
    np.testing.assert_allclose(sorted(learner.store.labels[:3]), expected)
    assert learner.store.weights[:3].sum() == 13


def test_weighted_merges_average_by_the_samples_each_point_stands_for():
    store = ClusteredStore(1, capacity=2, label_weight=0.0, merge='weighted')
    store.insert_batch(np.array([[0.0], [10.0]]), np.array([1.0, 5.0]))
    store.insert(np.array([0.1]), 2.0)  # merges with 0.0: weights 1 and 1
    store.insert(np.array([0.2]), 4.0)  # merges with that cluster: weights 2 and 1
    order = np.argsort(store.points[:2, 0])
    np.testing.assert_allclose(store.points[:2, 0][order], [0.1, 10.0])
    np.testing.assert_allclose(store.labels[:2][order], [(1.0 + 2.0 + 4.0) / 3, 5.0])


def test_a_label_weight_keeps_similar_looking_points_at_distinct_distances_apart():
    for label_weight, expected in ((0.0, [1.5, 2.1]), (10.0, [1.0, 2.05])):
        store = ClusteredStore(1, capacity=2, label_weight=label_weight)
        store.insert_batch(np.array([[0.0], [0.01]]), np.array([1.0, 2.0]))
        store.insert(np.array([0.3]), 2.1)
        np.testing.assert_allclose(sorted(store.labels[:2]), expected)


def test_store_options_are_checked():
    with pytest.raises(ConfigurationError):
        ClusteredStore(2, merge='median')
    with pytest.raises(ConfigurationError):
        ClusteredStore(2, label_weight=-1.0)


def test_clustered_learner_bound_with_batches_larger_than_capacity(scene):
    learner = KnnClusteredLearner(24, capacity=50)
    histograms, distances = training_set(scene, 400)
    learner.learn(histograms, distances)
    assert learner.training_samples == 50
    assert learner.store.weights[:50].sum() == 400  # every sample is represented


@pytest.mark.parametrize('kind', ['knn', 'knn_fifo', 'knn_clustered', 'widrow_hoff'])
def test_bad_samples_are_refused_and_leave_the_learner_unchanged(kind):
    learner = make_learner(kind, 3)
    learner.learn(np.array([[0.2, 0.3, 0.5]]), np.array([1.0]))
    before = {k: v.copy() for k, v in learner.state().items()}
    for histograms, labels in [
        (np.ones((2, 4)), np.ones(2)),
        (np.ones((2, 3)), np.ones(3)),
        (np.array([[np.nan, 0.5, 0.5]]), np.ones(1)),
        (np.ones((1, 3)), np.array([np.inf])),
    ]:
        with pytest.raises(LearnerError):
            learner.learn(histograms, labels)
    for key, value in learner.state().items():
        np.testing.assert_array_equal(value, before[key])
    with pytest.raises(LearnerError):
        learner.estimate(np.ones(5))


def test_unknown_learner_and_bad_parameters_are_configuration_errors():
    with pytest.raises(ConfigurationError):
        make_learner('svm', 24)
    with pytest.raises(ConfigurationError):
        make_learner('knn', 24, capacity=5)
    with pytest.raises(ConfigurationError):
        make_learner('knn_clustered', 24, capacity=1)
