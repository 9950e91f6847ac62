"""One learner per model folder (core.folder_lock): a second holder is refused, naming the
first; the lock is given back on release (and by the kernel when a process dies)."""

import json

import pytest
from delfly_ssl_learner.core.errors import ConfigurationError
from delfly_ssl_learner.core.folder_lock import LOCK_NAME, FolderInUseError, FolderLock, describe

pytestmark = pytest.mark.unit

LIVE = {'node': '/learner', 'graph': 'sim_learning', 'ros_domain': '7', 'host': 'ground'}


def test_a_second_learner_is_refused_the_folder_with_the_holders_name(tmp_path):
    folder = tmp_path / 'models' / 'default'
    first = FolderLock(folder, LIVE)
    first.acquire()
    assert first.held and (folder / LOCK_NAME).is_file()
    record = json.loads((folder / LOCK_NAME).read_text())
    assert record['graph'] == 'sim_learning' and record['pid'] > 0
    second = FolderLock(folder, {'node': '/learner', 'graph': 'replay_learning'})
    with pytest.raises(FolderInUseError) as refused:
        second.acquire()
    message = str(refused.value)
    assert str(folder) in message
    assert 'node /learner of graph sim_learning, ROS domain 7, host ground' in message
    assert 'model_directory:=' in message and isinstance(refused.value, ConfigurationError)
    assert not second.held
    first.release()
    second.acquire()  # free again
    assert json.loads((folder / LOCK_NAME).read_text())['graph'] == 'replay_learning'
    second.release()
    second.release()  # twice is harmless


def test_another_vehicles_folder_is_another_lock(tmp_path):
    one = FolderLock(tmp_path / 'delfly1', LIVE)
    two = FolderLock(tmp_path / 'delfly2', LIVE)
    one.acquire()
    two.acquire()
    assert one.held and two.held
    one.release()
    two.release()


def test_a_holder_record_that_cannot_be_read_still_gives_a_message():
    assert describe({}) == 'holder unknown'
    assert describe({'pid': 12}) == 'pid 12'
