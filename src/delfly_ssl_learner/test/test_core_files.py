"""Model and dictionary files that try to crash, hang or bloat the reader are refused.

Each hostile file must give the project's own error (ModelFileError / DictionaryError, a
CoreError) with a reason, within seconds: never RecursionError, never a hang on a FIFO.
"""

import json
import os

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    CoreError,
    DictionaryError,
    ModelFileError,
    TextonDictionary,
    _fileio,
    load_dictionary,
    load_model,
    make_learner,
    save_dictionary,
    save_model,
)
from delfly_ssl_learner.core._fileio import canonical_bytes, document_checksum, json_depth

pytestmark = pytest.mark.unit

LOADERS = {
    'model': (load_model, ModelFileError),
    'dictionary': (load_dictionary, DictionaryError),
}


def deep_json(tmp_path, depth=100_000):
    path = tmp_path / 'deep.json'
    path.write_text('[' * depth + ']' * depth)
    return path


def deep_inside_object(tmp_path):
    path = tmp_path / 'deep_object.json'
    path.write_text('{"format": "x", "a": ' + '{"b": ' * 50_000 + '1' + '}' * 50_000 + '}')
    return path


def fifo(tmp_path):
    path = tmp_path / 'model.fifo'
    os.mkfifo(path)
    return path


def directory(tmp_path):
    path = tmp_path / 'a_directory.json'
    path.mkdir()
    return path


def symlink_to_fifo(tmp_path):
    link = tmp_path / 'link.json'
    link.symlink_to(fifo(tmp_path))
    return link


def char_device(tmp_path):
    return '/dev/zero'  # endless: reading it whole would never end


def too_large(tmp_path):
    path = tmp_path / 'large.json'
    with path.open('wb') as stream:
        stream.truncate(_fileio.MAX_FILE_BYTES + 1)  # sparse: no disk used
    return path


def not_utf8(tmp_path):
    path = tmp_path / 'binary.json'
    path.write_bytes(b'{"format": "\xff\xfe"}')
    return path


HOSTILE = {
    'deep array': (deep_json, 'nested'),
    'deep object': (deep_inside_object, 'nested'),
    'FIFO': (fifo, 'a FIFO'),
    'symlink to a FIFO': (symlink_to_fifo, 'a FIFO'),
    'directory': (directory, 'a directory'),
    'character device': (char_device, 'character device'),
    'larger than the limit': (too_large, 'larger than the limit'),
    'not UTF-8': (not_utf8, 'not a text file'),
}


@pytest.mark.parametrize('kind', sorted(LOADERS))
@pytest.mark.parametrize('hostile', sorted(HOSTILE))
def test_hostile_files_are_refused_with_the_projects_error(
    tmp_path, within_seconds, kind, hostile
):
    load, error = LOADERS[kind]
    make, reason = HOSTILE[hostile]
    path = make(tmp_path)
    with pytest.raises(error, match=reason) as caught:
        within_seconds(lambda: load(path))
    assert isinstance(caught.value, CoreError)


def test_a_file_growing_past_the_limit_while_read_is_refused(tmp_path, monkeypatch):
    path = tmp_path / 'm.json'
    save_model(path, {'full': make_learner('knn', 24)}, 'd')
    real_fstat = os.fstat

    def fstat_says_small(fd):  # the size seen at fstat is not what is read afterwards
        result = real_fstat(fd)
        return os.stat_result((*result[:6], 10, *result[7:]))

    monkeypatch.setattr(_fileio.os, 'fstat', fstat_says_small)
    limit = path.stat().st_size - 1
    with pytest.raises(ModelFileError, match='grew beyond'):
        _fileio.read_document(path, 'delfly-ssl-model', ModelFileError, limit)


def test_depth_counts_only_brackets_outside_strings():
    assert json_depth('{"a": [1, [2]]}') == 3
    assert json_depth('"[[[[[["') == 0
    assert json_depth(r'{"a": "x\"[[[", "b": [{}]}') == 3
    assert json_depth('[' * 1000) == 1000
    assert json_depth('') == 0


def test_saved_files_nest_far_below_the_limit(tmp_path):
    save_model(tmp_path / 'm.json', {'full': make_learner('knn', 24)}, 'd', {'note': 'x'})
    save_dictionary(TextonDictionary(np.full((2, 5, 5, 3), 100.0)), tmp_path / 'd.textons')
    for name in ('m.json', 'd.textons'):
        assert json_depth((tmp_path / name).read_text()) <= _fileio.MAX_JSON_DEPTH // 4


def test_streamed_checksum_equals_the_checksum_of_the_canonical_bytes(tmp_path):
    import hashlib

    learner = make_learner('knn', 24)
    learner.learn(np.random.default_rng(0).random((50, 24)), np.linspace(0.5, 3, 50))
    path = tmp_path / 'm.json'
    save_model(path, {'full': learner}, 'd', {'text': 'é\u2028"\\', 'n': 1e-300})
    document = json.loads(path.read_text())
    body = {k: v for k, v in document.items() if k != 'sha256'}
    assert document_checksum(document) == hashlib.sha256(canonical_bytes(body)).hexdigest()
    assert document['sha256'] == document_checksum(document)
    assert load_model(path).learners['full'].training_samples == 50


@pytest.mark.parametrize('shape', [[2**70], [10**30, 0], [1] * 40, [-1], 'x'])
def test_forged_array_shapes_are_refused_not_overflowed(tmp_path, shape):
    path = tmp_path / 'm.json'
    save_model(path, {'full': make_learner('knn', 24)}, 'd')
    document = json.loads(path.read_text())
    document['regions']['full']['labels']['shape'] = shape
    document['sha256'] = document_checksum(document)
    path.write_text(json.dumps(document))
    with pytest.raises(ModelFileError, match='shape'):
        load_model(path)
