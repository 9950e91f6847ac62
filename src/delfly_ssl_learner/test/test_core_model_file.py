"""Model files: round trip of every learner, and every kind of refused file."""

import json

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    DictionaryMismatchError,
    ModelFileError,
    load_model,
    make_learner,
    save_model,
)
from delfly_ssl_learner.core._fileio import document_checksum

pytestmark = pytest.mark.unit

KINDS = ['knn_clustered', 'knn', 'knn_fifo', 'widrow_hoff']


def trained(kind, scene, count=120):
    learner = make_learner(kind, 24, **({'capacity': 50} if 'knn_' in kind else {}))
    distances = np.linspace(0.5, 4, count)
    learner.learn(np.array([scene.histogram(d) for d in distances]), distances)
    return learner


@pytest.mark.parametrize('kind', KINDS)
def test_round_trip_gives_identical_estimates(tmp_path, scene, kind):
    learners = {'front': trained(kind, scene), 'left': trained(kind, scene)}
    path = tmp_path / 'model.json'
    save_model(path, learners, 'dict-1', metadata={'near_collisions': 3})
    contents = load_model(path, expected_dictionary_id='dict-1', expected_num_bins=24)
    assert contents.learner_kind == kind and contents.dictionary_id == 'dict-1'
    assert contents.metadata == {'near_collisions': 3}
    queries = np.array([scene.histogram(d) for d in (0.7, 2.0, 3.5)])
    for region, learner in learners.items():
        np.testing.assert_allclose(
            contents.learners[region].estimate_many(queries)[0], learner.estimate_many(queries)[0]
        )
        assert contents.learners[region].training_samples == learner.training_samples
    assert sorted(p.name for p in tmp_path.iterdir()) == ['model.json']


def test_clustered_store_continues_identically_after_reload(tmp_path, scene):
    original = trained('knn_clustered', scene)
    save_model(tmp_path / 'm.json', {'full': original}, 'd')
    reloaded = load_model(tmp_path / 'm.json').learners['full']
    more = np.array([scene.histogram(d) for d in np.linspace(1, 3, 30)])
    labels = np.linspace(1, 3, 30)
    original.learn(more, labels)
    reloaded.learn(more, labels)
    np.testing.assert_allclose(reloaded.state()['points'], original.state()['points'])


@pytest.fixture
def saved(tmp_path, scene):
    path = tmp_path / 'model.json'
    save_model(path, {'full': trained('knn_clustered', scene)}, 'dict-1')
    return path


def rewrite(path, change, resign=False):
    document = json.loads(path.read_text())
    change(document)
    if resign:
        document['sha256'] = document_checksum(document)
    path.write_text(json.dumps(document))


def test_truncated_file_is_refused(saved):
    saved.write_bytes(saved.read_bytes()[:-200])
    with pytest.raises(ModelFileError, match='truncated'):
        load_model(saved)


def test_edited_file_fails_the_checksum(saved):
    rewrite(saved, lambda d: d['parameters'].update(k=1))
    with pytest.raises(ModelFileError, match='checksum'):
        load_model(saved)


@pytest.mark.parametrize(
    ('change', 'reason'),
    [
        (lambda d: d.update(format_version=99), 'version'),
        (lambda d: d.update(learner='svm'), 'unknown learner'),
        (lambda d: d['parameters'].update(capacity=10**9), 'capacity'),
        (lambda d: d['parameters'].update(capacity=1), r'capacity must lie within 2\.\.'),
        (lambda d: d['parameters'].update(k=2.5), 'k must be an integer'),
        (lambda d: d['parameters'].update(merge='median'), 'merge must be one of'),
        (lambda d: d.update(parameters=[]), 'must be an object'),
        (lambda d: d['parameters'].update(pickle='x'), 'subset'),
        (lambda d: d.update(num_bins=True), 'num_bins'),
        (lambda d: d['regions']['full']['points'].update(shape=[3, 24]), 'bytes'),
        (lambda d: d['regions']['full']['points'].update(dtype='|O'), 'dtype'),
        (lambda d: d['regions']['full'].pop('labels'), 'labels'),
        (lambda d: d.update(regions={}), 'no regions'),
        (lambda d: d.update(format='something-else'), 'format'),
    ],
)
def test_forged_files_with_a_valid_checksum_are_refused(saved, change, reason):
    rewrite(saved, change, resign=True)
    with pytest.raises(ModelFileError, match=reason):
        load_model(saved)


def test_non_finite_values_are_refused(saved, scene):
    learner = trained('knn', scene)
    learner._points[0, 0] = np.nan
    save_model(saved, {'full': learner}, 'dict-1')
    with pytest.raises(ModelFileError, match='non-finite'):
        load_model(saved)


def test_wrong_dictionary_or_bin_count_is_refused(saved):
    with pytest.raises(DictionaryMismatchError, match='dictionary'):
        load_model(saved, expected_dictionary_id='another')
    with pytest.raises(DictionaryMismatchError, match='bins'):
        load_model(saved, expected_num_bins=16)


def test_not_a_model_file_is_refused(tmp_path):
    (tmp_path / 'x.json').write_bytes(b'\xff\xfe\x00garbage')
    with pytest.raises(ModelFileError):
        load_model(tmp_path / 'x.json')
    (tmp_path / 'y.json').write_text('[1, 2, 3]')
    with pytest.raises(ModelFileError, match='object'):
        load_model(tmp_path / 'y.json')
    with pytest.raises(ModelFileError, match='cannot read'):
        load_model(tmp_path / 'missing.json')


def test_service_paths_are_confined_to_the_model_directory(tmp_path):
    from delfly_ssl_learner.core import confined_model_path

    models = tmp_path / 'models'
    models.mkdir()
    assert confined_model_path(models, '') == (models / 'model.json').resolve()
    assert confined_model_path(models, 'flight2.json') == (models / 'flight2.json').resolve()
    assert confined_model_path(models, str(models / 'a.json')) == (models / 'a.json').resolve()
    (models / 'escape').symlink_to(tmp_path)
    for bad in ('../x.json', '/etc/passwd', 'escape/x.json', '.'):
        with pytest.raises(ModelFileError, match='outside'):
            confined_model_path(models, bad)


def test_model_files_get_the_mode_of_a_plain_open(tmp_path):
    """Atomic writes go through a private temp file; the result must not stay 0600."""
    import os

    old = os.umask(0o022)
    try:
        save_model(tmp_path / 'shared.json', {'full': make_learner('knn', 24)}, 'd')
    finally:
        os.umask(old)
    assert (tmp_path / 'shared.json').stat().st_mode & 0o777 == 0o644
