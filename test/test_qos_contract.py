"""The QoS of the design's topics (DESIGN.md §4, kept beside the repository) is defined once,
in delfly_runtime.qos, for every node of every package: a best-effort publisher never reaches
a reliable subscriber, so no node may define a profile of its own or pass a bare history
depth (rclpy's `10`: reliable, volatile) where a named profile belongs."""

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.node

SRC = Path(__file__).resolve().parents[1] / 'src'
NODE_MODULES = sorted(SRC.glob('delfly_*/delfly_*/**/*_node.py'))
CREATE = {'create_publisher': 2, 'create_subscription': 3}  # index of the qos argument


def test_every_node_of_every_package_is_checked() -> None:
    names = {path.stem for path in NODE_MODULES}
    assert {'sim_node', 'replay_node', 'record_node', 'bridge_node', 'view_node'} <= names
    assert {'histogram_node', 'proximity_node', 'learner_node', 'avoidance_node'} <= names


@pytest.mark.parametrize('path', NODE_MODULES, ids=lambda p: p.stem)
def test_a_node_uses_the_named_profiles_only(path: Path) -> None:
    tree = ast.parse(path.read_text())
    problems = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        name = getattr(node.func, 'attr', getattr(node.func, 'id', ''))
        if name == 'QoSProfile':
            problems.append(f'line {node.lineno}: a QoSProfile of its own')
        index = CREATE.get(name)
        if index is None:
            continue
        qos = node.args[index] if len(node.args) > index else None
        qos = next((k.value for k in node.keywords if k.arg == 'qos_profile'), qos)
        if isinstance(qos, ast.Constant):
            problems.append(f'line {node.lineno}: {name} with the bare QoS {qos.value!r}')
    assert not problems, f'{path.name}: {problems}'


def test_the_profiles_of_the_contract() -> None:
    rclpy_qos = pytest.importorskip('rclpy.qos')
    from delfly_runtime import qos

    reliable, best_effort = (
        rclpy_qos.ReliabilityPolicy.RELIABLE,
        rclpy_qos.ReliabilityPolicy.BEST_EFFORT,
    )
    latched = rclpy_qos.DurabilityPolicy.TRANSIENT_LOCAL
    assert qos.SENSOR_DATA.reliability == best_effort
    for profile in (qos.RELIABLE, qos.FRAMES_IN, qos.STATUS, qos.DIAGNOSTICS, qos.CLOCK):
        assert profile.reliability == reliable
    assert qos.STATUS.durability == latched and qos.DICTIONARY is qos.STATUS
    assert qos.qos_for_topic('/delfly1/camera/image_raw') is qos.SENSOR_DATA
    assert qos.qos_for_topic('learner/status') is qos.STATUS
    assert qos.qos_for_topic('cmd_vel') is qos.RELIABLE
