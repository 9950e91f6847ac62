"""The view's ros2msg schemas, made from the installed .msg files, describe every type it
forwards as rosbags' Jazzy typestore does (the same sections, fields and constants), and a
missing type is a clear error."""

import pytest

pytest.importorskip('ament_index_python')
from delfly_bringup.view.schemas import SEPARATOR, SchemaError, ros2msg_schema  # noqa: E402

pytestmark = pytest.mark.unit

STANDARD = [
    'sensor_msgs/msg/Image',
    'sensor_msgs/msg/Range',
    'nav_msgs/msg/Odometry',
    'diagnostic_msgs/msg/DiagnosticArray',
]


def sections(schema: str) -> dict[str, list[str]]:
    """{type: [type name, ...]} of a ros2msg schema; default values (ROS 2 only) left out."""
    parts = schema.strip().split(f'\n{SEPARATOR}\n')
    result = {'': parts[0].splitlines()}
    for part in parts[1:]:
        head, _, body = part.partition('\n')
        result[head.removeprefix('MSG: ')] = body.splitlines()
    return {
        key: sorted(' '.join(line.split()[:2]) for line in lines) for key, lines in result.items()
    }


@pytest.mark.parametrize('typename', STANDARD)
def test_a_schema_has_the_sections_and_fields_of_the_typestores(typename):
    typesys = pytest.importorskip('rosbags.typesys')
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    expected, _ = store.generate_msgdef(typename, ros_version=2)
    assert sections(ros2msg_schema(typename)) == sections(expected)


def test_a_project_type_has_its_nested_types():
    schema = ros2msg_schema('delfly_ssl_msgs/msg/DistanceEstimateArray')
    found = sections(schema)
    assert 'delfly_ssl_msgs/DistanceEstimate' in found and 'std_msgs/Header' in found
    assert any(line.startswith('delfly_ssl_msgs/DistanceEstimate[]') for line in found[''])


def test_an_unknown_type_is_a_schema_error():
    with pytest.raises(SchemaError, match='no package'):
        ros2msg_schema('no_such_msgs/msg/Thing')
    with pytest.raises(SchemaError, match='cannot read'):
        ros2msg_schema('std_msgs/msg/NoSuchType')
