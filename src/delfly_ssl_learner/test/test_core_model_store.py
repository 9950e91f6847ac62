"""The model-file policy (core.ModelStore): whose model a path is, what an autoload that does
not fit does, and the cleaning that keeps the model directory from piling up."""

from __future__ import annotations

import datetime as dt
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from delfly_ssl_learner.core import _fileio, model_store
from delfly_ssl_learner.core.errors import ConfigurationError, ModelFileError
from delfly_ssl_learner.core.learners import make_learner
from delfly_ssl_learner.core.model_file import save_model
from delfly_ssl_learner.core.model_store import ModelStore, safe_part, vehicle_name

DICT_A = '43416eb0ad2c3de9'
DICT_B = '0123456789abcdef'


def learners(kind: str = 'knn_clustered', samples: int = 20, bins: int = 8) -> dict:
    rng = np.random.default_rng(samples)
    made = {}
    for region in ('front', 'left'):
        learner = make_learner(kind, bins, **({} if kind == 'widrow_hoff' else {'k': 3}))
        features = rng.dirichlet(np.ones(bins), samples)
        learner.learn(features, rng.uniform(0.5, 3.0, samples))
        made[region] = learner
    return made


def write_model(path: Path, kind: str = 'knn_clustered', dictionary: str = DICT_A) -> bytes:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_model(path, learners(kind), dictionary, metadata={'regions': ['front', 'left']})
    return path.read_bytes()


def refused_files(folder: Path) -> list[Path]:
    return sorted(folder.glob('*.refused-*'))


# --- paths ----------------------------------------------------------------------------------


@pytest.mark.unit
def test_the_default_path_names_vehicle_learner_kind_and_dictionary(tmp_path):
    store = ModelStore(tmp_path, vehicle_name('/delfly1'))
    assert (
        store.path('knn_clustered', DICT_A)
        == tmp_path / 'delfly1' / f'knn_clustered-{DICT_A}.json'
    )
    assert store.path('knn', DICT_A) != store.path('knn_clustered', DICT_A)
    assert store.path('knn', DICT_A) != store.path('knn', DICT_B)
    other = ModelStore(tmp_path, vehicle_name('/delfly2'))
    assert other.path('knn', DICT_A).parent == tmp_path / 'delfly2'
    assert vehicle_name('/') == vehicle_name('') == 'default'
    assert vehicle_name('/fleet/delfly2') == 'fleet.delfly2'


@pytest.mark.unit
def test_path_parts_are_sanitised_and_stay_in_the_directory(tmp_path):
    store = ModelStore(tmp_path, '../../etc')
    for dictionary in ('../../x', '/etc/passwd', 'a/b', '..', ''):
        path = store.path('knn', dictionary)
        assert tmp_path in path.parents and path.parent.parent == tmp_path, path
    assert safe_part('a b/c\0d') == 'a_b_c_d' and safe_part('...') == '_'
    assert len(safe_part('x' * 500)) == 64


@pytest.mark.unit
def test_an_explicit_model_file_is_possible_and_confined(tmp_path):
    assert ModelStore(tmp_path, 'v', 'model.json').path('knn', DICT_A) == tmp_path / 'model.json'
    named = ModelStore(tmp_path, 'v', 'models/{learner}_{dictionary}.json')
    assert named.path('knn', DICT_A) == tmp_path / 'models' / f'knn_{DICT_A}.json'
    for bad in ('../model.json', '/tmp/elsewhere.json', '{vehicle}/{owner}.json', '{learner'):
        with pytest.raises(ConfigurationError):
            ModelStore(tmp_path, 'v', bad)
    with pytest.raises(ConfigurationError):
        ModelStore('', 'v')


@pytest.mark.unit
def test_service_paths_are_confined_to_the_directory(tmp_path):
    store = ModelStore(tmp_path, 'delfly1')
    own = tmp_path / 'delfly1'
    assert store.service_path('', 'knn', DICT_A) == store.path('knn', DICT_A)
    assert store.service_path('flight2.json', 'knn', DICT_A) == own / 'flight2.json'
    assert store.service_path(str(own / 'a.json'), 'knn', DICT_A) == own / 'a.json'
    # Issue 20: delfly1 saved over delfly2's model with `delfly2/...`; now that is a file of
    # delfly1's own, and every way out of its folder is refused.
    assert store.service_path('delfly2/knn.json', 'knn', DICT_A) == own / 'delfly2' / 'knn.json'
    for bad in ('../x.json', '/etc/passwd', 'a/../../x.json', '../delfly2/knn.json'):
        with pytest.raises(ModelFileError, match='outside the model directory'):
            store.service_path(bad, 'knn', DICT_A)
    own.mkdir()
    (own / 'out').symlink_to(tmp_path / 'delfly2')
    with pytest.raises(ModelFileError):
        store.service_path('out/x.json', 'knn', DICT_A)
    # A NUL or another control character, or a name that is no model file.
    for bad, why in (('x\0y.json', 'control characters (0x00)'), ('a\nb.json', '0x0a'),
                     ('x', 'ends in .json')):  # fmt: skip
        with pytest.raises(ModelFileError, match=re.escape(why)):
            store.service_path(bad, 'knn', DICT_A)
    with pytest.raises(ModelFileError, match='no expected texton dictionary'):
        store.service_path('', 'knn', None)


# --- autoload -------------------------------------------------------------------------------


@pytest.mark.unit
def test_an_absent_model_starts_fresh_and_a_fitting_one_is_loaded(tmp_path):
    store = ModelStore(tmp_path, 'delfly1')
    outcome = store.autoload('knn_clustered', DICT_A)
    assert outcome.state == 'absent' and outcome.contents is None
    assert 'starting fresh' in outcome.message
    write_model(store.path('knn_clustered', DICT_A))
    loaded = store.autoload('knn_clustered', DICT_A, num_bins=8)
    assert loaded.state == 'loaded' and loaded.contents.learner_kind == 'knn_clustered'
    assert loaded.contents.learners['front'].training_samples == 20
    assert refused_files(store.path('knn', DICT_A).parent) == []


@pytest.mark.unit
@pytest.mark.parametrize(
    ('why', 'prepare', 'reason'),
    [
        ('another dictionary', lambda p: write_model(p, dictionary=DICT_B), DICT_B),
        ('another learner kind', lambda p: write_model(p, kind='knn'), 'holds a knn model'),
        ('truncated', lambda p: p.write_bytes(write_model(p)[:300]), 'truncated or not JSON'),
        ('forged', lambda p: p.write_text('{"format": "delfly-ssl-model", "sha256": "0"}'), ''),
        ('binary', lambda p: p.write_bytes(b'\xff\xfe\x00' * 100), ''),
        ('deeply nested', lambda p: p.write_text('[' * 100_000), ''),
        ('empty', lambda p: p.write_bytes(b''), ''),
        ('a folder', lambda p: p.mkdir(), 'not a regular file'),
    ],
)
def test_an_autoload_that_does_not_fit_is_kept_aside_and_starts_fresh(
    tmp_path, why, prepare, reason
):
    store = ModelStore(tmp_path, 'delfly1', 'model.json')
    path = store.path('knn_clustered', DICT_A)
    prepare(path)
    before = path.read_bytes() if path.is_file() else None
    outcome = store.autoload('knn_clustered', DICT_A)
    assert outcome.state == 'refused' and outcome.contents is None, why
    assert not path.exists(), 'the refused file must not stay where autosave writes'
    assert outcome.kept is not None and outcome.kept.parent == tmp_path
    assert outcome.kept.name.startswith('model.json.refused-')
    if before is not None:
        assert outcome.kept.read_bytes() == before
    assert reason in outcome.reason
    message = outcome.message
    assert 'refused' in message and outcome.kept.name in message and 'starting fresh' in message
    assert f'a knn_clustered model of texton dictionary {DICT_A}' in message
    assert '\n' not in message  # one log line


@pytest.mark.unit
def test_a_fifo_as_the_model_file_is_refused_without_blocking(tmp_path):
    store = ModelStore(tmp_path, 'delfly1')
    path = store.path('knn', DICT_A)
    path.parent.mkdir()
    os.mkfifo(path)
    result: list = []
    worker = threading.Thread(target=lambda: result.append(store.autoload('knn', DICT_A)))
    worker.start()
    worker.join(5.0)
    assert not worker.is_alive(), 'autoload hangs on a FIFO'
    assert result[0].state == 'refused' and 'not a regular file' in result[0].reason
    assert not path.exists() and result[0].kept.exists()


@pytest.mark.unit
def test_a_refused_file_never_overwrites_an_earlier_one(tmp_path, monkeypatch):
    class FrozenClock(dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return dt.datetime(2026, 12, 14, 19, 0, 0, tzinfo=tz)

    monkeypatch.setattr(_fileio.dt, 'datetime', FrozenClock)  # where refused files are named
    store = ModelStore(tmp_path, 'v', 'model.json')
    path = store.path('knn', DICT_A)
    contents = []
    for index in range(3):
        path.write_text(f'damaged {index}')
        contents.append(path.read_bytes())
        store.autoload('knn', DICT_A)
    kept = refused_files(tmp_path)
    assert len(kept) == 3
    assert sorted(p.read_bytes() for p in kept) == sorted(contents)


@pytest.mark.unit
def test_a_refused_file_that_cannot_be_moved_is_never_overwritten(tmp_path, monkeypatch):
    store = ModelStore(tmp_path, 'v')
    path = store.path('knn_clustered', DICT_A)
    trained = write_model(path, kind='knn')

    def refuse_to_move(*_args, **_kwargs):
        raise PermissionError(13, 'Permission denied')

    monkeypatch.setattr(os, 'link', refuse_to_move)
    monkeypatch.setattr(os, 'rename', refuse_to_move)
    outcome = store.autoload('knn_clustered', DICT_A)
    monkeypatch.undo()
    assert outcome.state == 'refused' and outcome.kept is None
    assert 'could not be moved aside' in outcome.message
    assert store.is_blocked(path)
    with pytest.raises(ModelFileError, match='not overwritten'):
        store.save(path, learners(), DICT_A)
    assert path.read_bytes() == trained


@pytest.mark.unit
def test_save_creates_the_vehicle_folder_and_reads_back(tmp_path):
    store = ModelStore(tmp_path / 'models', 'delfly2')
    path = store.path('knn', DICT_A)
    store.save(path, learners('knn'), DICT_A, {'regions': ['front', 'left']})
    contents = store.read(path, 'knn', DICT_A, 8)
    assert set(contents.learners) == {'front', 'left'}
    with pytest.raises(ModelFileError, match='holds a knn model'):
        store.read(path, 'knn_clustered', DICT_A)
    with pytest.raises(ModelFileError, match='cannot read'):
        store.read(tmp_path / 'missing.json', 'knn', DICT_A)


# --- cleaning -------------------------------------------------------------------------------

INTERRUPTED_SAVE = """
import os, sys
from pathlib import Path
from delfly_ssl_learner.core.model_file import save_model
from delfly_ssl_learner.core.learners import make_learner
import numpy as np
learner = make_learner('knn', 8, k=3)
learner.learn(np.full((4, 8), 0.125), np.ones(4))
os.replace = lambda *args: os._exit(9)  # killed after writing the temp file, before rename
save_model(Path(sys.argv[1]), {'front': learner}, 'abc')
"""


def interrupted_save(target: Path) -> Path:
    """Run a real save in a process that dies before its rename; returns the temp file."""
    target.parent.mkdir(parents=True, exist_ok=True)
    before = set(target.parent.iterdir())
    result = subprocess.run(
        [sys.executable, '-c', INTERRUPTED_SAVE, str(target)], capture_output=True, check=False
    )
    assert result.returncode == 9, result.stderr.decode()
    (temp,) = set(target.parent.iterdir()) - before
    return temp


def age(path: Path, seconds: float) -> None:
    past = time.time() - seconds
    os.utime(path, (past, past))


@pytest.mark.integration
def test_temp_files_of_interrupted_saves_are_removed_at_start(tmp_path):
    store = ModelStore(tmp_path, 'delfly1')
    own = store.path('knn', DICT_A)
    old_temp = interrupted_save(own)
    assert old_temp.name.startswith(f'.{own.name}.') and old_temp.name.endswith('.tmp')
    age(old_temp, 60)
    fresh_temp = interrupted_save(own)  # maybe a save running right now: left alone
    root_temp = interrupted_save(tmp_path / 'model.json')  # the old single-file layout
    age(root_temp, 60)
    other_vehicle = interrupted_save(tmp_path / 'delfly2' / 'knn.json')
    age(other_vehicle, 60)
    keep = [own.parent / 'notes.tmp', own.parent / '.hidden', own.parent / '.x.json.tmp']
    for path in keep:
        path.write_text('not ours')
        age(path, 60)
    write_model(own, kind='knn')
    report = store.clean_at_start()
    assert sorted(report.temp_files) == sorted([old_temp, root_temp])
    assert not old_temp.exists() and not root_temp.exists()
    assert fresh_temp.exists() and other_vehicle.exists() and own.exists()
    assert all(path.exists() for path in keep)


@pytest.mark.unit
def test_refused_files_are_capped_to_the_newest_few(tmp_path):
    store = ModelStore(tmp_path, 'delfly1', keep_refused=5)
    folder = tmp_path / 'delfly1'
    folder.mkdir()
    names = [f'knn-{DICT_A}.json.refused-20261201T0000{second:02d}000000Z' for second in range(6)]
    names += ['model.json.refused-20251101-101010', 'model.json.refused-20251101-101011']
    for name in names:
        (folder / name).write_text(name)
    (folder / f'knn-{DICT_A}.json').write_text('the model itself')
    report = store.clean_at_start()
    kept = sorted(p.name for p in refused_files(folder))
    assert kept == sorted(names[1:6])  # the two old-style ones and the oldest new one go
    assert len(report.refused_files) == 3 and (folder / f'knn-{DICT_A}.json').exists()
    # Refusing one more keeps the cap.
    write_model(store.path('knn', DICT_A), kind='widrow_hoff')
    outcome = store.autoload('knn', DICT_A)
    assert outcome.kept in refused_files(folder) and len(refused_files(folder)) == 5
    with pytest.raises(ConfigurationError):
        ModelStore(tmp_path, 'v', keep_refused=0)


# --- save policy: kept models, service calls ------------------------------------------------


def snapshot_of(kind: str = 'knn_clustered', dictionary: str = DICT_A, samples: int = 20):
    return model_store.ModelSnapshot(kind, learners(kind, samples), dictionary, {'n': samples})


@pytest.mark.unit
def test_a_model_whose_save_fails_at_a_switch_is_kept_retried_and_handed_back(tmp_path):
    store = ModelStore(tmp_path, 'delfly1')
    path = store.path('knn_clustered', DICT_A)
    path.mkdir(parents=True)  # a folder where the file goes: every save fails
    snapshot = snapshot_of(samples=30)
    with pytest.raises((ModelFileError, OSError)):
        store.write(path, snapshot)
    assert store.unsaved == {}  # an autosave's failure: the node keeps it marked instead
    with pytest.raises((ModelFileError, OSError)):
        store.write(path, snapshot, keep_if_failed=True)
    assert store.unsaved == {path: snapshot}
    written, failed = store.retry_unsaved()
    assert written == [] and [p for p, _ in failed] == [path] and path in store.unsaved
    # Its dictionary returns before the file could be written: the kept model comes back,
    # newer than any file, and is marked as still to be written.
    outcome = store.model_for('knn_clustered', DICT_A, None, autoload=True)
    assert outcome.state == 'loaded' and outcome.unsaved and outcome.path == path
    assert outcome.contents.learners['front'].training_samples == 30
    assert outcome.contents.metadata == {'n': 30} and store.unsaved == {}
    # Kept again, then written once the path is free; nothing is lost on the way.
    with pytest.raises((ModelFileError, OSError)):
        store.write(path, snapshot, keep_if_failed=True)
    path.rmdir()
    written, failed = store.retry_unsaved()
    assert written == [path] and failed == [] and store.unsaved == {}
    read = store.read(path, 'knn_clustered', DICT_A)
    assert read.learners['front'].training_samples == 30


@pytest.mark.unit
def test_model_for_prefers_memory_then_the_file_then_fresh(tmp_path):
    store = ModelStore(tmp_path, 'delfly1')
    assert store.model_for('knn_clustered', DICT_A, None, autoload=True).state == 'absent'
    write_model(store.path('knn_clustered', DICT_A))
    assert store.model_for('knn_clustered', DICT_A, None, autoload=False) is None
    from_file = store.model_for('knn_clustered', DICT_A, None, autoload=True)
    assert from_file.state == 'loaded' and not from_file.unsaved


@pytest.mark.unit
def test_a_blocked_path_has_no_save_path(tmp_path, monkeypatch):
    store = ModelStore(tmp_path, 'delfly1')
    path = store.path('knn', DICT_A)
    assert store.save_path('knn', DICT_A) == path
    write_model(path, kind='widrow_hoff')

    def cannot_move(*_args, **_kwargs):
        raise PermissionError(13, 'Permission denied')

    monkeypatch.setattr(model_store.os, 'link', cannot_move)
    monkeypatch.setattr(model_store.os, 'rename', cannot_move)
    assert store.autoload('knn', DICT_A).kept is None
    assert store.save_path('knn', DICT_A) is None  # the refused model is never overwritten


@pytest.mark.unit
def test_service_calls_are_confined_and_checked(tmp_path):
    store = ModelStore(tmp_path / 'models', 'delfly1')
    with pytest.raises(ModelFileError, match='outside the model directory'):
        store.save_as('../escape.json', 'knn_clustered', DICT_A, snapshot_of())
    assert not (tmp_path / 'escape.json').exists()
    with pytest.raises(ModelFileError, match='nothing to save'):
        store.save_as('', 'knn_clustered', DICT_A, None)
    with pytest.raises(ModelFileError, match='no expected texton dictionary'):
        store.save_as('', 'knn_clustered', None, snapshot_of())
    path = store.save_as('copy.json', 'knn_clustered', DICT_A, snapshot_of())
    assert path == (tmp_path / 'models' / 'delfly1' / 'copy.json').resolve() and path.is_file()
    loaded_path, contents = store.load_from('copy.json', 'knn_clustered', DICT_A)
    assert loaded_path == path and contents.dictionary_id == DICT_A
    with pytest.raises(ModelFileError, match='no expected texton dictionary'):
        store.load_from('copy.json', 'knn_clustered', None)
    with pytest.raises(ModelFileError, match='knn_clustered model'):
        store.load_from('copy.json', 'knn', DICT_A)
    with pytest.raises(ModelFileError, match='outside the model directory'):
        store.load_from('/etc/passwd', 'knn_clustered', DICT_A)
