"""One base exception for the package: `except SimBridgeError` catches what it raises on
purpose, and each error keeps its built-in kind for callers that expect that."""

import pytest
from delfly_sim_bridge.bag.mcap_scan import NotMcapError, RecordError
from delfly_sim_bridge.bag.reader import BagReader, BagReadError
from delfly_sim_bridge.bag.repair import BagRepairError
from delfly_sim_bridge.bag.replay import ReplayConfigError, parse_remaps
from delfly_sim_bridge.bag.typestore import TypestoreError
from delfly_sim_bridge.bag.writer import BagDiskError, BagWriteError
from delfly_sim_bridge.errors import SimBridgeError
from delfly_sim_bridge.sim import SimConfig, SimConfigError
from delfly_sim_bridge.sim.render import RenderError
from delfly_sim_bridge.sim.simulator import SimError
from delfly_sim_bridge.sim.textures import TextureError

pytestmark = pytest.mark.node

KINDS = {
    BagReadError: RuntimeError,
    BagRepairError: RuntimeError,
    BagWriteError: RuntimeError,
    BagDiskError: RuntimeError,
    TypestoreError: RuntimeError,
    NotMcapError: ValueError,
    RecordError: ValueError,
    ReplayConfigError: ValueError,
    SimConfigError: ValueError,
    RenderError: ValueError,
    SimError: ValueError,
    TextureError: ValueError,
}


@pytest.mark.parametrize('error', list(KINDS), ids=lambda error: error.__name__)
def test_every_error_derives_from_the_base_and_keeps_its_kind(error):
    assert issubclass(error, SimBridgeError)
    assert issubclass(error, KINDS[error])


def test_the_message_type_error_of_the_recorder_too():
    replay_node = pytest.importorskip('delfly_sim_bridge.replay_node')
    assert issubclass(replay_node.MessageTypeError, SimBridgeError)
    assert issubclass(replay_node.MessageTypeError, LookupError)


def test_real_failures_are_caught_by_the_base(tmp_path):
    not_a_bag = tmp_path / 'notes.mcap'
    not_a_bag.write_text('not an MCAP file')
    with pytest.raises(SimBridgeError):
        BagReader(str(not_a_bag))
    with pytest.raises(SimBridgeError):
        SimConfig.from_dict({'no_such_parameter': 1.0})
    with pytest.raises(SimBridgeError):
        parse_remaps(['no-separator'])
