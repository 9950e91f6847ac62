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
from delfly_ssl_learner.core.learners import (
    ALL_LEARNER_PARAMETERS,
    LEARNER_PARAMETERS,
    checked_parameters,
    learner_parameters,
)

pytestmark = pytest.mark.unit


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


def assert_store_holds(store, points, labels, weights, capacity) -> int:
    """The store holds exactly what the full pair search made; its count."""
    n = store.count
    assert n == len(labels) <= capacity
    np.testing.assert_allclose(store.points[:n], points)
    np.testing.assert_allclose(store.labels[:n], labels)
    np.testing.assert_allclose(store.weights[:n], weights)
    return n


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
            n = assert_store_holds(store, points, labels, weights, capacity)
            if n > 1:
                dists = ((store.points[:n, None] - store.points[None, :n]) ** 2).sum(-1)
                dists += (label_weight * (labels[:, None] - labels[None])) ** 2
                if merge == 'ward':
                    dists *= weights[:, None] * weights[None] / (weights[:, None] + weights[None])
                np.fill_diagonal(dists, np.inf)
                np.testing.assert_allclose(store.nn_dist[:n], dists.min(axis=1), atol=1e-12)


@pytest.mark.parametrize('merge', ['plain', 'ward'])
@pytest.mark.parametrize('data', ['random', 'chain', 'clusters', 'stars'])
def test_the_pairing_by_blocks_equals_full_pair_search_on_stores_of_hundreds(merge, data):
    """Stores large enough that the pairing matches a block of the cheapest points first
    (and grows it when that block holds too few greedy edges), against the full search."""
    rng = np.random.default_rng(11)
    capacity, label_weight = 150, 0.2 if merge == 'ward' else 0.0
    store = ClusteredStore(3, capacity, label_weight=label_weight, merge=merge)
    points, labels, weights = np.empty((0, 3)), np.empty(0), np.empty(0)
    grown = []
    block = store._distances

    def counted(rows, n, columns=None):
        if columns is not None:
            grown.append((n, columns.size))
        return block(rows, n, columns)

    store._distances = counted
    for round_ in range(5):
        size = int(rng.integers(40, 100))
        if data == 'random':
            new_points = rng.random((size, 3))
        elif data == 'chain':  # each point's nearest neighbour is the one before: few mutual
            new_points = np.zeros((size, 3))  # (pairs; chains of other ratios: no near-ties)
            new_points[:, 0] = (1.07 + 0.013 * round_) ** np.arange(size) + 1000.0 * round_
        elif data == 'stars':  # six points around each hub: one cheap edge per seven points
            hubs = rng.random((size // 7 + 1, 3)) * 1000.0
            spokes = np.vstack([np.eye(3), -np.eye(3)])
            rays = spokes[None] * (1.0 + 0.01 * rng.random((hubs.shape[0], 6, 1)))
            new_points = np.concatenate([hubs[:, None], hubs[:, None] + rays], axis=1)
            new_points = new_points.reshape(-1, 3)[:size]
        else:  # tight clusters far apart: the cheap edges all inside them
            centres = rng.random((6, 3)) * 100.0
            new_points = centres[rng.integers(0, 6, size)] + 0.01 * rng.random((size, 3))
        new_labels = rng.random(size)
        store.insert_batch(new_points, new_labels)
        points, labels, weights = brute_force_insert(
            points, labels, new_points, new_labels, capacity, weights, merge, label_weight
        )
        assert_store_holds(store, points, labels, weights, capacity)
    assert any(size < n for n, size in grown)  # blocks of part of the store were matched
    if data == 'stars':  # too few greedy edges among the cheapest points: the block grew
        assert len({n for n, _ in grown}) < len(grown)


def test_exact_duplicates_merge_first_and_ties_go_to_the_lower_index():
    """Equal costs (documented tie-break): the pairing takes, among equal edges, those of
    the lower indices, as one greedy order would; zero-cost duplicates go before the rest."""
    store = ClusteredStore(2, capacity=6, label_weight=0.0, merge='plain')
    far = np.array([[10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [40.0, 0.0]])
    same = np.tile([[1.0, 1.0]], (6, 1))  # six copies: three zero-cost merges
    store.insert_batch(far, np.array([1.0, 2.0, 3.0, 4.0]))
    store.insert_batch(same, np.arange(6, dtype=float))
    assert store.count == 6 and store.merges == 4
    points = store.points[:6]
    weights = store.weights[:6]
    # Three zero-cost pairs among the copies (0+1, 2+3, 4+5 of the batch), and one more:
    # the copies' merged points are 12.7 from the first far point, the far points 10 apart:
    # the first two far points (the lower indices of three equal 10.0 edges).
    np.testing.assert_allclose(points[:, 1], [0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(points[:3, 0], [15.0, 30.0, 40.0])
    np.testing.assert_allclose(store.labels[3:6], [0.5, 2.5, 4.5])
    assert sorted(weights) == [1, 1, 2, 2, 2, 2]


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


# --- the one table of every learner kind's parameters -------------------------------------------


@pytest.mark.parametrize('kind', ['knn_clustered', 'knn', 'knn_fifo', 'widrow_hoff'])
def test_the_table_names_exactly_what_each_learner_takes_with_its_defaults(kind):
    learner = make_learner(kind, 4)
    assert learner.parameters() == {p.name: p.default for p in LEARNER_PARAMETERS[kind]}
    assert {p.name for p in LEARNER_PARAMETERS[kind]} <= {p.name for p in ALL_LEARNER_PARAMETERS}
    # From a node's values (every kind's parameters): only this kind's are taken.
    every = {p.name: p.default for p in ALL_LEARNER_PARAMETERS}
    assert learner_parameters(kind, every) == learner.parameters()
    assert learner_parameters(kind, {}) == learner.parameters()


@pytest.mark.parametrize(
    ('kind', 'name', 'value', 'reason'),
    [
        ('knn', 'k', 0, r'k must lie within 1\.\.1000, got 0'),
        ('knn', 'k', 1001, 'within 1..1000'),
        ('knn', 'k', 2.0, 'k must be an integer'),
        ('knn', 'k', True, 'k must be an integer'),
        ('knn_fifo', 'capacity', 0, 'within 1..200000'),
        ('knn_clustered', 'capacity', 1, r'capacity must lie within 2\.\.200000'),
        ('knn_clustered', 'label_weight', -0.1, r'within \[0, 1e\+06\]'),
        ('knn_clustered', 'label_weight', math.nan, 'must be finite'),
        ('knn_clustered', 'merge', 'median', 'must be one of plain, weighted, ward'),
        ('knn_clustered', 'pairing', 'random', 'must be one of disjoint, sequential'),
        ('widrow_hoff', 'learning_rate', 0.0, r'within \(0, 1\]'),
        ('widrow_hoff', 'learning_rate', 1.5, r'within \(0, 1\]'),
        ('knn', 'capacity', 5, 'must be a subset of'),
        ('widrow_hoff', 'k', 3, 'must be a subset of'),
    ],
)
def test_every_range_is_the_tables_wherever_a_learner_is_made(kind, name, value, reason):
    with pytest.raises(ConfigurationError, match=reason):
        make_learner(kind, 4, **{name: value})
    with pytest.raises(ConfigurationError, match=reason):
        checked_parameters(kind, {name: value})


def test_the_learners_themselves_check_with_the_table():
    with pytest.raises(ConfigurationError, match='within 1..1000'):
        KnnLearner(4, k=0)
    with pytest.raises(ConfigurationError, match=r'within 2\.\.200000'):
        ClusteredStore(4, capacity=1)
    with pytest.raises(ConfigurationError, match=r'\(0, 1\]'):
        WidrowHoffLearner(4, learning_rate=2.0)
    assert KnnFifoLearner(4, capacity=1).capacity == 1
    assert checked_parameters('widrow_hoff', {'learning_rate': 1}) == {'learning_rate': 1.0}


def test_run_time_parameters_retune_a_learner_that_keeps_its_points(scene):
    """k, label_weight, merge, pairing and learning_rate change in flight; the clustered
    store's neighbour table is rebuilt for the new merge cost, so it is the table a store
    made with the new values from the same points has; capacity is fixed while running."""
    from delfly_ssl_learner.core.learners import run_time_changes

    histograms, distances = training_set(scene, 300)
    tuned = KnnClusteredLearner(24, capacity=100)
    tuned.learn(histograms, distances)
    tuned.retune(k=2, label_weight=2.0, merge='plain', pairing='sequential')
    assert tuned.parameters() == {
        'k': 2,
        'capacity': 100,
        'label_weight': 2.0,
        'merge': 'plain',
        'pairing': 'sequential',
    }
    same = KnnClusteredLearner(24, k=2, capacity=100, label_weight=2.0, merge='plain')
    same.load_state(tuned.state())
    n = tuned.store.count
    assert np.array_equal(tuned.store.nn[:n], same.store.nn[:n])
    assert np.allclose(tuned.store.nn_dist[:n], same.store.nn_dist[:n])
    assert tuned.training_samples == 100
    with pytest.raises(ConfigurationError, match='k must lie within'):
        tuned.retune(k=0)
    widrow = WidrowHoffLearner(24)
    widrow.retune(learning_rate=0.2)
    assert widrow.learning_rate == 0.2
    with pytest.raises(ConfigurationError, match='no run-time parameter'):
        widrow.retune(k=3)
    assert run_time_changes('knn_fifo', {'k': 5, 'capacity': 500}, {'k': 3, 'capacity': 500}) == {
        'k': 3
    }
    with pytest.raises(ConfigurationError, match='capacity of knn_fifo cannot change'):
        run_time_changes('knn_fifo', {'capacity': 500}, {'capacity': 100})
    assert [p.name for p in ALL_LEARNER_PARAMETERS if not p.run_time] == ['capacity']
