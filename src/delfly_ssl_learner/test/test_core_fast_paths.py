"""The core's fast paths pinned against straightforward reference implementations.

The per-frame estimate, the clustered store's distance rows and the histogram matching were
rewritten for speed (fewer passes and temporaries, a batched histogram of many frames); the
results must stay bit for bit those of the plain formulas they replaced.
"""

import math
import threading

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    HistogramExtractor,
    ImageError,
    KnnClusteredLearner,
    KnnFifoLearner,
    KnnLearner,
    LearnerError,
    TextonDictionary,
)
from delfly_ssl_learner.core.in_flight import InFlightDictionary, in_flight_histograms
from delfly_ssl_learner.core.learners import MERGE_RULES

pytestmark = pytest.mark.unit


def reference_scores(points, row):
    """The scores as first written: |p|² - 2 p·x."""
    return np.einsum('ij,ij->i', points, points) - 2.0 * (points @ row)


def reference_estimate(points, labels, row, k):
    """The k-NN estimate as first written: scores |p|² - 2 p·x, the k lowest."""
    scores = reference_scores(points, row)
    chosen = labels[scores.argpartition(k - 1)[:k]] if labels.size > k else labels
    chosen = chosen.tolist()
    mean = sum(chosen) / len(chosen)
    return mean, math.sqrt(sum((v - mean) ** 2 for v in chosen) / len(chosen))


def histogram_rows(rng, count, bins=24):
    return rng.dirichlet(np.full(bins, 0.5), count)


@pytest.mark.parametrize('cls', [KnnLearner, KnnFifoLearner, KnnClusteredLearner])
def test_estimate_equals_the_reference_bit_for_bit(cls):
    rng = np.random.default_rng(11)
    learner = cls(24, k=5)
    learner.learn(histogram_rows(rng, 700), rng.uniform(0.5, 4.0, 700))
    points, labels, _ = learner._stored()
    queries = histogram_rows(rng, 300)
    # Duplicated stored points make exact ties in the scores.
    queries[:20] = points[:20]
    for row in queries:
        got = learner.estimate(row)
        assert (got.distance, got.spread) == reference_estimate(points, labels, row, 5)
    # And against an exact full sort by |x - p|² (well separated random data: no ties).
    for row in queries[20:60]:
        exact = np.argsort(((points - row) ** 2).sum(1))[:5]
        assert learner.estimate(row).distance == pytest.approx(labels[exact].mean(), rel=1e-12)


@pytest.mark.parametrize('k', [1, 5, 8, 9, 40])
def test_estimate_keeps_argpartitions_neighbours_through_ties(k):
    """Duplicated stored points with other labels tie exactly (equal rows get equal scores):
    the estimate stays bit for bit the one first written, whose neighbours argpartition
    picks among the tied; without a tie at the k-th, the plain formula |x - p|² gives the
    same neighbours."""
    rng = np.random.default_rng(k)
    points = histogram_rows(rng, 300)
    points[150:200] = points[100:150]  # 50 duplicates, far in the store from their twin
    points[250:260] = points[100]  # and one point 11 times
    labels = rng.uniform(0.5, 4.0, 300)
    learner = KnnLearner(24, k=k)
    learner.learn(points, labels)
    queries = np.concatenate([points[95:160], points[[100, 250, 7]], histogram_rows(rng, 40)])
    queries[-10:] = points[100:110] + rng.normal(0.0, 0.01, (10, 24))  # near a duplicated pair
    tied = 0
    for row in queries:
        scores = reference_scores(points, row)
        first = labels[scores.argpartition(k - 1)[:k]]
        ordered = np.sort(scores)
        tie = ordered[k] == ordered[k - 1]
        tied += int(tie)
        got = learner.estimate(row)
        assert (got.distance, got.spread) == reference_estimate(points, labels, row, k)
        assert got.distance == pytest.approx(first.mean(), rel=1e-14)
        assert got.distance == sum(first.tolist()) / k
        if not tie:
            plain = np.argsort(((points - row) ** 2).sum(1), kind='stable')[:k]
            assert sorted(labels[plain].tolist()) == sorted(first.tolist())
    assert tied >= 10  # the k-th score fell inside a tie that often


def test_estimate_converts_other_inputs_and_refuses_a_wrong_size():
    rng = np.random.default_rng(2)
    learner = KnnLearner(24, k=3)
    learner.learn(histogram_rows(rng, 50), rng.uniform(0.5, 4.0, 50))
    row = histogram_rows(rng, 1)[0]
    expected = learner.estimate(row)
    assert learner.estimate(row.tolist()) == expected  # a list
    assert learner.estimate(row.astype(np.float32)).distance == pytest.approx(
        expected.distance, rel=1e-6
    )
    assert learner.estimate(row[None, :]) == expected  # (1, R)
    strided = np.repeat(row, 2)[::2]  # a non-contiguous view
    assert learner.estimate(strided) == expected
    with pytest.raises(LearnerError):
        learner.estimate(np.zeros(23))
    few = KnnLearner(24, k=5)  # fewer points than k: all of them
    points, labels = histogram_rows(rng, 3), np.array([1.0, 2.0, 4.0])
    few.learn(points, labels)
    assert few.estimate(row).distance == pytest.approx(7.0 / 3.0)
    assert (few.estimate(row).distance, few.estimate(row).spread) == reference_estimate(
        points, labels, row, 5
    )


def reference_distances(store, rows, n):
    """ClusteredStore._distances as first written (one expression per term)."""
    block = store.points[rows]
    dists = store.norms[rows][:, None] + store.norms[None, :n] - 2.0 * (block @ store.points[:n].T)
    if store.label_weight > 0:
        gaps = store.labels[rows][:, None] - store.labels[None, :n]
        dists += (store.label_weight * gaps) ** 2
    if store.merge_rule == 'ward':
        mine, theirs = store.weights[rows][:, None], store.weights[None, :n]
        dists *= mine * theirs / (mine + theirs)
    np.maximum(dists, 0.0, out=dists)
    dists[np.arange(rows.size), rows] = np.inf
    return dists


@pytest.mark.parametrize('merge', MERGE_RULES)
@pytest.mark.parametrize('label_weight', [0.0, 0.1])
def test_store_distance_rows_equal_the_reference_bit_for_bit(merge, label_weight):
    rng = np.random.default_rng(5)
    learner = KnnClusteredLearner(24, capacity=200, merge=merge, label_weight=label_weight)
    learner.learn(histogram_rows(rng, 500), rng.uniform(0.5, 4.0, 500))  # merged: weights > 1
    store = learner.store
    assert store.weights[: store.count].max() > 1
    n = store.count
    ones = np.flatnonzero(store.weights[:n] == 1)  # one weight: the grouped factors
    heavy = np.flatnonzero(store.weights[:n] > 1)
    assert ones.size >= 4 and heavy.size >= 1
    mixed = np.concatenate([ones, ones, heavy[:1]])  # two weights among the rows
    for rows in (np.arange(n), rng.choice(n, 17, replace=False), np.array([3]), ones, mixed):
        np.testing.assert_array_equal(
            store._distances(rows, n), reference_distances(store, rows, n)
        )


def random_dictionary(rng, num_textons, integer):
    textons = rng.uniform(0, 255, (num_textons, 5, 5, 3))
    return TextonDictionary(np.rint(textons) if integer else textons)


def reference_bins(extractor, image, encoding):
    """Each grid patch's nearest texton by the full squared distance, counted per region."""
    if encoding == 'mono8':
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif encoding == 'bgr8':
        image = image[:, :, ::-1]
    textons = extractor.dictionary.flat().astype(np.float64)
    size = extractor.dictionary.patch_size
    out = np.zeros((len(extractor.regions), extractor.dictionary.num_textons))
    for region, (ys, xs) in enumerate(extractor.patch_origins(*image.shape[:2])):
        for y, x in zip(ys, xs, strict=True):
            patch = image[y : y + size, x : x + size].astype(np.float64).ravel()
            out[region, np.argmin(((textons - patch) ** 2).sum(1))] += 1
    return out / extractor.patches_per_region


@pytest.mark.parametrize('grid,num_textons', [((10, 7), 24), ((20, 14), 48)])
@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'mono8'])
def test_batched_histograms_equal_frame_by_frame_and_the_reference(grid, num_textons, encoding):
    rng = np.random.default_rng(num_textons)
    shape = (12, 96, 128) if encoding == 'mono8' else (12, 96, 128, 3)
    images = rng.integers(0, 256, shape, dtype=np.uint8)
    images[:4] = images[:4] // 64 * 64  # few grey levels: many equal patches
    for integer in (True, False):
        extractor = HistogramExtractor(random_dictionary(rng, num_textons, integer), grid=grid)
        # Integer textons: a frame's distances in one product (exact, frame by frame and
        # in blocks); it must agree with the two-step product and the reference.
        assert (extractor._exact_rows is not None) == integer
        frame_by_frame = np.stack([extractor.compute_bins(image, encoding) for image in images])
        many = extractor.compute_bins_many(images, encoding)
        assert many.shape == (12, 3, num_textons)
        np.testing.assert_array_equal(many, frame_by_frame)
        np.testing.assert_array_equal(extractor.compute_bins_many(list(images), encoding), many)
        if integer:  # the one-product path against the two-step one, ties included
            two_step = HistogramExtractor(extractor.dictionary, grid=grid)
            two_step._exact_rows = None
            np.testing.assert_array_equal(two_step.compute_bins_many(images, encoding), many)
            for image, bins in zip(images, many, strict=True):
                np.testing.assert_array_equal(two_step.compute_bins(image, encoding), bins)
        if integer:  # |t|² - 2 p·t is exact for integer textons: the plain argmin agrees
            for image, bins in zip(images[:3], many[:3], strict=True):
                np.testing.assert_array_equal(bins, reference_bins(extractor, image, encoding))


def test_batched_histograms_of_many_blocks_and_of_random_and_blurred_sampling():
    rng = np.random.default_rng(9)
    dictionary = random_dictionary(rng, 24, False)
    images = rng.integers(0, 256, (70, 48, 64, 3), dtype=np.uint8)
    extractor = HistogramExtractor(dictionary, grid=(20, 14))
    # 3 × 280 patches of 75 values a frame: about 16 frames per gather block, so 5 blocks.
    np.testing.assert_array_equal(
        extractor.compute_bins_many(images),
        np.stack([extractor.compute_bins(image, 'rgb8') for image in images]),
    )
    for options in ({'sampling': 'random', 'seed': 4}, {'blur_sigma': 1.0}):
        batched = HistogramExtractor(dictionary, **options).compute_bins_many(images[:5])
        single = HistogramExtractor(dictionary, **options)
        expected = np.stack([single.compute_bins(image, 'rgb8') for image in images[:5]])
        np.testing.assert_array_equal(batched, expected)


def test_batched_histograms_refuse_bad_blocks():
    rng = np.random.default_rng(1)
    extractor = HistogramExtractor(random_dictionary(rng, 8, True))
    assert extractor.compute_bins_many([]).shape == (0, 3, 8)
    assert extractor.compute_bins_many(np.zeros((0, 96, 128, 3), np.uint8)).shape == (0, 3, 8)
    with pytest.raises(ImageError, match='share a shape'):
        extractor.compute_bins_many(
            [np.zeros((96, 128, 3), np.uint8), np.zeros((96, 120, 3), np.uint8)]
        )
    with pytest.raises(ImageError, match='dtype'):
        extractor.compute_bins_many(np.zeros((2, 96, 128, 3), np.float32))
    with pytest.raises(ImageError, match=r'\(H, W, 3\)'):
        extractor.compute_bins_many(np.zeros((2, 96, 128), np.uint8), 'rgb8')
    with pytest.raises(ImageError, match='unsupported encoding'):
        extractor.compute_bins_many(np.zeros((2, 96, 128, 3), np.uint8), 'yuv422')
    with pytest.raises(ImageError, match='narrower'):
        extractor.compute_bins_many(np.zeros((2, 3, 3, 3), np.uint8))


def test_in_flight_histograms_in_blocks_equal_frame_by_frame():
    rng = np.random.default_rng(6)
    dictionary = random_dictionary(rng, 16, False)
    images = rng.integers(0, 256, (23, 48, 64, 3), dtype=np.uint8)
    frames = [(0.1 * i, image, 'rgb8') for i, image in enumerate(images)]
    frames[9] = (0.9, images[9][:, :, ::-1].copy(), 'bgr8')  # another encoding mid-block
    frames[15] = (1.5, images[15][:40], 'rgb8')  # another size mid-block
    extractor = HistogramExtractor(dictionary)
    for block_frames in (1, 4, 256):
        stream = InFlightDictionary(dictionary=dictionary)
        out = list(in_flight_histograms(frames, stream, block_frames=block_frames))
        assert [item[0] for item in out] == [frame[0] for frame in frames]
        assert {item[2] for item in out} == {dictionary.dictionary_id}
        for (_, image, encoding), (_, bins, _) in zip(frames, out, strict=True):
            expected = extractor.compute_bins(image, encoding)
            np.testing.assert_array_equal(np.stack([bins[name] for name in bins]), expected)


def test_in_flight_histograms_fail_at_the_bad_frame_after_the_good_ones():
    rng = np.random.default_rng(8)
    dictionary = random_dictionary(rng, 8, True)
    good = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    frames = [(0.1 * i, good, 'rgb8') for i in range(5)]
    frames[3] = (0.3, good.astype(np.float32), 'rgb8')  # same shape, wrong dtype
    produced = []
    with pytest.raises(ImageError, match='dtype'):
        for item in in_flight_histograms(frames, InFlightDictionary(dictionary=dictionary)):
            produced.append(item[0])
    assert produced == [0.0, 0.1, 0.2]


def test_one_product_histograms_across_sizes_and_threads():
    """The [patches, 1] work array is kept between frames: another image size gets its own,
    and threads sharing an extractor never share it."""
    rng = np.random.default_rng(12)
    dictionary = random_dictionary(rng, 24, True)
    extractor = HistogramExtractor(dictionary, grid=(10, 7))
    assert extractor._exact_rows is not None
    large = rng.integers(0, 256, (20, 96, 128, 3), dtype=np.uint8)
    small = rng.integers(0, 256, (20, 48, 64, 3), dtype=np.uint8)
    expected = {
        'large': HistogramExtractor(dictionary, grid=(10, 7)).compute_bins_many(large),
        'small': HistogramExtractor(dictionary, grid=(10, 7)).compute_bins_many(small),
    }
    for index in range(20):  # sizes alternating on one extractor
        np.testing.assert_array_equal(
            extractor.compute_bins(large[index], 'rgb8'), expected['large'][index]
        )
        np.testing.assert_array_equal(
            extractor.compute_bins(small[index], 'rgb8'), expected['small'][index]
        )
    failures = []

    def work(images, reference):
        for _ in range(50):
            for image, bins in zip(images, reference, strict=True):
                if not np.array_equal(extractor.compute_bins(image, 'rgb8'), bins):
                    failures.append(1)

    threads = [
        threading.Thread(target=work, args=(large, expected['large'])),
        threading.Thread(target=work, args=(large[::-1], expected['large'][::-1])),
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not failures
