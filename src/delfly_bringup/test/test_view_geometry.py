"""The live view's pure helpers: what it draws on the image and in the scene, the CDR image
header it reads, its events, and their Foxglove and RViz renderings (no rclpy node)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from delfly_bringup.view.foxglove_messages import event_log, image_annotations, scene_update
from delfly_bringup.view.geometry import (
    CameraGeometry,
    ModeTracker,
    Pose2D,
    SceneModel,
    ViewInputError,
    controller_mode,
    image_header_from_cdr,
    image_plan,
    odom_pose_from_cdr,
    ray_end,
    room_edges,
    yaw_from_quaternion,
)
from delfly_bringup.view.markers import scene_markers
from delfly_sim_bridge.bag.typestore import make_typestore
from visualization_msgs.msg import Marker

pytestmark = pytest.mark.unit

STORE = make_typestore()


def _image_cdr(frame_id: str, width: int = 128, height: int = 96, sec: int = 12) -> bytes:
    image, header, time = (
        STORE.types[name]
        for name in ('sensor_msgs/msg/Image', 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time')
    )
    message = image(
        header=header(stamp=time(sec=sec, nanosec=250_000_000), frame_id=frame_id),
        height=height,
        width=width,
        encoding='rgb8',
        is_bigendian=0,
        step=width * 3,
        data=np.zeros(width * height * 3, dtype=np.uint8),
    )
    return bytes(STORE.serialize_cdr(message, 'sensor_msgs/msg/Image'))


# -- image ---------------------------------------------------------------------------------------


def test_image_plan_splits_where_the_histogram_regions_split() -> None:
    plan = image_plan(128, 96, {'front': 1.5, 'left': 0.75}, front_split=0.5, full_scale=3.0)
    assert plan.split_x == 64.0
    front, left = plan.labels
    assert (front.region, front.x0, front.x1) == ('front', 64.0, 128.0)
    assert (left.region, left.x0, left.x1) == ('left', 0.0, 64.0)
    assert front.text == 'front 1.50 m' and left.text == 'left 0.75 m'
    assert front.bar == pytest.approx(0.5) and left.bar == pytest.approx(0.25)
    moved = image_plan(100, 80, {}, front_split=0.3)
    assert moved.split_x == pytest.approx(30.0)
    assert moved.labels[0].x0 == pytest.approx(30.0)


def test_image_plan_shows_missing_and_far_estimates_honestly() -> None:
    plan = image_plan(128, 96, {'front': math.nan, 'left': 9.0}, full_scale=3.0)
    front, left = plan.labels
    assert front.text == 'front: no samples yet' and front.bar == 0.0
    assert left.bar == 1.0  # clipped at full scale, the text keeps the value
    assert left.text == 'left 9.00 m'
    # a region the learner did not send is drawn as missing, not dropped
    assert image_plan(128, 96, {'front': 1.0}).labels[1].text == 'left: no samples yet'


@pytest.mark.parametrize('size', [(0, 96), (128, -1)])
def test_image_plan_refuses_an_empty_image(size) -> None:
    with pytest.raises(ViewInputError, match='image size'):
        image_plan(*size, {})


@pytest.mark.parametrize('frame_id', ['', 'cam', 'camera', 'camera_optical_frame'])
def test_image_header_is_read_from_cdr_at_every_frame_id_alignment(frame_id) -> None:
    stamp, width, height, encoding = image_header_from_cdr(_image_cdr(frame_id, 160, 120))
    assert (width, height, encoding) == (160, 120, 'rgb8')
    assert stamp == 12_250_000_000


@pytest.mark.parametrize(
    'data', [b'', b'\x00\x01\x00\x00\x01', _image_cdr('camera')[:30], b'\x07\x07' + bytes(60)]
)
def test_image_header_refuses_what_is_not_a_serialized_image(data) -> None:
    with pytest.raises(ViewInputError, match='sensor_msgs/Image|CDR'):
        image_header_from_cdr(data)


def _odom_cdr(frame_id: str, child: str, x: float, y: float, yaw: float) -> bytes:
    types = STORE.types
    odometry = types['nav_msgs/msg/Odometry']
    header = types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=3, nanosec=0), frame_id=frame_id
    )
    pose = types['geometry_msgs/msg/Pose'](
        position=types['geometry_msgs/msg/Point'](x=x, y=y, z=1.25),
        orientation=types['geometry_msgs/msg/Quaternion'](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    twist = types['geometry_msgs/msg/Twist'](
        linear=types['geometry_msgs/msg/Vector3'](x=0.55, y=0.0, z=0.0),
        angular=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.1),
    )
    message = odometry(
        header=header,
        child_frame_id=child,
        pose=types['geometry_msgs/msg/PoseWithCovariance'](
            pose=pose, covariance=np.arange(36, dtype=np.float64)
        ),
        twist=types['geometry_msgs/msg/TwistWithCovariance'](
            twist=twist, covariance=np.zeros(36, dtype=np.float64)
        ),
    )
    return bytes(STORE.serialize_cdr(message, 'nav_msgs/msg/Odometry'))


@pytest.mark.parametrize(
    ('frame_id', 'child'), [('', ''), ('odom', 'base_link'), ('map', 'b'), ('abc', 'abcdefgh')]
)
def test_odometry_pose_is_read_from_cdr_at_every_alignment(frame_id, child) -> None:
    pose = odom_pose_from_cdr(_odom_cdr(frame_id, child, 1.5, -2.25, 2.0))
    assert (pose.x, pose.y, pose.z) == (1.5, -2.25, 1.25)
    assert pose.yaw == pytest.approx(2.0)


@pytest.mark.parametrize(
    'data', [b'', b'\x00\x01\x00\x00', _odom_cdr('odom', 'base_link', 1, 2, 0)[:40], b'\x09' * 80]
)
def test_odometry_reader_refuses_what_is_not_odometry(data) -> None:
    with pytest.raises(ViewInputError, match='nav_msgs/Odometry'):
        odom_pose_from_cdr(data)


# -- scene ---------------------------------------------------------------------------------------


def test_region_bearings_follow_the_camera_yaw_offset() -> None:
    camera = CameraGeometry(hfov_deg=60.0, yaw_offset_deg=15.0, front_split=0.5)
    front, left = camera.bearing('front'), camera.bearing('left')
    # the centre columns of the halves are symmetric about the camera axis
    assert front + left == pytest.approx(2 * math.radians(15.0))
    # the right half's centre column: a quarter of the width right of the axis
    assert front == pytest.approx(math.radians(15.0) - math.atan(0.5 * math.tan(math.radians(30))))
    assert left > front
    with pytest.raises(ViewInputError, match='unknown region'):
        camera.bearing('up')


def test_room_edges_outline_the_simulators_box() -> None:
    edges = room_edges(4.0, 3.0, 2.5)
    assert len(edges) == 12
    lengths = sorted(round(math.dist(a, b), 6) for a, b in edges)
    assert lengths == [2.5] * 4 + [3.0] * 4 + [4.0] * 4
    corners = {p for edge in edges for p in edge}
    assert corners == {(x, y, z) for x in (0, 4.0) for y in (0, 3.0) for z in (0, 2.5)}
    with pytest.raises(ViewInputError):
        room_edges(4.0, 0.0, 2.5)


def test_scene_keeps_a_decimated_bounded_trajectory() -> None:
    scene = SceneModel(max_trajectory=10, min_step=0.05)
    for i in range(100):
        scene.add_pose(Pose2D(0.01 * i, 0.0, 1.0, 0.0))  # 1 cm steps: every fifth is kept
    assert len(scene.trajectory) == 10  # bounded
    steps = np.diff(np.array(scene.trajectory)[:, 0])
    assert np.all(steps >= 0.05 - 1e-9)
    assert scene.pose == Pose2D(0.99, 0.0, 1.0, 0.0)
    with pytest.raises(ViewInputError, match='non-finite'):
        scene.add_pose(Pose2D(math.nan, 0.0, 1.0, 0.0))
    assert scene.pose.x == 0.99  # the bad pose changed nothing


def test_rays_point_along_each_regions_bearing_from_the_vehicle() -> None:
    scene = SceneModel()
    scene.set_estimates({'front': 1.0})  # no pose yet: nothing to draw from
    assert scene.rays == {}
    assert scene.add_near_collision() is None
    scene.add_pose(Pose2D(2.0, 1.0, 1.0, math.pi / 2))
    scene.set_estimates({'front': 1.0, 'left': math.nan, 'full': 3.0})
    assert set(scene.rays) == {'front'}  # NaN draws no ray; 'full' is not a direction
    end = ray_end(scene.pose, scene.rays['front'])
    bearing = math.pi / 2 + scene.camera.bearing('front')
    assert end == pytest.approx((2.0 + math.cos(bearing), 1.0 + math.sin(bearing), 1.0))
    assert scene.add_near_collision() == (2.0, 1.0, 1.0)


def test_yaw_from_quaternion() -> None:
    for yaw in (-3.0, -0.5, 0.0, 1.2, 3.1):
        assert yaw_from_quaternion(math.sin(yaw / 2), math.cos(yaw / 2)) == pytest.approx(yaw)


# -- events --------------------------------------------------------------------------------------


def test_controller_mode_changes_are_events_once() -> None:
    statuses = [('sim: simulator', {'frames': '3'}), ('avoidance', {'mode': 'vision'})]
    assert controller_mode(statuses) == 'vision'
    assert controller_mode([('learner', {'mode': 'x'})]) is None  # only the avoidance node's
    tracker = ModeTracker()
    assert tracker.update('proximity_only') == 'controller mode: proximity_only'
    assert tracker.update('proximity_only') is None
    assert tracker.update(None) is None  # a diagnostics array of another node
    assert tracker.update('vision') == 'controller mode: proximity_only -> vision'


# -- renderings ---------------------------------------------------------------------------------


def _scene_with_everything() -> SceneModel:
    scene = SceneModel()
    scene.room = (4.0, 4.0, 2.5)
    for i in range(5):
        scene.add_pose(Pose2D(1.0 + 0.1 * i, 2.0, 1.0, 0.0))
    scene.set_estimates({'front': 1.2, 'left': 0.8})
    scene.add_near_collision()
    return scene


def test_foxglove_messages_carry_what_the_plans_say() -> None:
    plan = image_plan(128, 96, {'front': 1.23, 'left': math.nan})
    encoded = image_annotations(plan, 5_500_000_000).encode()
    assert b'front 1.23 m' in encoded and b'left: no samples yet' in encoded
    scene = _scene_with_everything()
    encoded = scene_update(scene, 1, 'odom').encode()
    for entity in (b'room', b'trajectory', b'rays', b'near_collisions', b'odom'):
        assert entity in encoded
    scene.room = None  # the hardware bridge knows no room: no walls are drawn
    assert b'room' not in scene_update(scene, 1, 'odom').encode()
    assert b'near collision' in event_log('near collision at t = 3.0 s', 1, 'nc', True).encode()


def test_markers_render_the_same_scene_for_rviz() -> None:
    scene = _scene_with_everything()
    markers = {m.ns: m for m in scene_markers(scene, 2_000_000_001, 'odom').markers}
    assert set(markers) == {'trajectory', 'rays', 'near_collisions', 'room'}
    assert markers['trajectory'].type == Marker.LINE_STRIP
    assert len(markers['trajectory'].points) == len(scene.trajectory) == 5
    assert len(markers['rays'].points) == 4 and len(markers['rays'].colors) == 4
    assert markers['rays'].points[0].x == pytest.approx(1.4)  # from the vehicle
    assert len(markers['near_collisions'].points) == 1
    assert len(markers['room'].points) == 24
    stamp = markers['room'].header.stamp
    assert (stamp.sec, stamp.nanosec, markers['room'].header.frame_id) == (2, 1, 'odom')
