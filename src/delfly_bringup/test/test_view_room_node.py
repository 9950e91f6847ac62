"""The live view draws the room the simulator really flies: a sim node flying a room file or a
named room and the view node in one private context, the view's scene and its RViz markers
with that room's size and furniture (which the simulator's parameters do not say); a
simulator whose diagnostics do not give the room is asked for its parameters; bad room values
in the diagnostics are counted and the view keeps drawing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import rclpy
from ament_index_python.packages import get_package_share_directory
from delfly_runtime.diagnostics import diagnostic_status
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE
from delfly_sim_bridge.sim.obstacles import Box, Pillar
from delfly_sim_bridge.sim.rooms import ROOMS
from delfly_sim_bridge.sim_node import SimNode
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from sim_room_values import sim_room_values
from view_harness import Harness
from visualization_msgs.msg import Marker, MarkerArray

pytestmark = pytest.mark.node

FURNISHED_LAB = (
    Path(get_package_share_directory('delfly_sim_bridge')) / 'config/rooms/furnished_lab.yaml'
)


def _view_diagnostics(harness: Harness) -> dict[str, Any]:
    _, _, values = harness.node._diagnostics()
    return values


@pytest.mark.parametrize(
    ('room', 'size', 'furniture'),
    [
        (
            ('room_file', str(FURNISHED_LAB)),
            (6.0, 5.0, 2.5),
            # the table, the cupboard and the pillar: (marker, centre, size)
            [
                (Marker.CUBE, (2.0, 3.0, 0.375), (1.6, 0.9, 0.75)),
                (Marker.CUBE, (4.2, 4.75, 1.0), (1.8, 0.5, 2.0)),
                (Marker.CYLINDER, (4.3, 2.0, 1.25), (0.5, 0.5, 2.5)),
            ],
        ),
        (('room', 'gallery'), (5.0, 3.5, 2.5), []),
    ],
    ids=['furnished_lab', 'gallery'],
)
def test_the_view_draws_the_room_the_simulator_flies(
    context, tmp_path, room, size, furniture
) -> None:
    sim = SimNode(
        context=context,
        parameter_overrides=[Parameter(room[0], value=room[1]), Parameter('seed', value=1)],
    )
    # sim_node's own name (a graph names it `sim`, the view's default)
    harness = Harness(context, tmp_path, sim_node='delfly_sim', markers=True, http_port=-1)
    harness.executor.add_node(sim)
    received: list[MarkerArray] = []
    harness.probe.create_subscription(MarkerArray, 'view/markers', received.append, RELIABLE)
    try:
        # Both answers are in: the diagnostics' room, and the parameters (the default room's
        # size: they do not say which room it flies), which do not replace it.
        assert harness.spin_until(
            lambda: (
                harness.node.room_source == 'diagnostics' and harness.node.sim_geometry is not None
            ),
            timeout=20.0,
        )
        assert harness.node.sim_geometry['room_width'] == 4.0  # the parameter's default
        assert harness.node.scene.room == size
        assert len(harness.node.scene.obstacles) == len(furniture)
        values = _view_diagnostics(harness)
        assert (values['room_source'], values['obstacles_drawn']) == (
            'diagnostics',
            len(furniture),
        )
        assert not any(key.startswith('rejected_') for key in values)

        def drawn() -> list[Marker]:
            return [m for m in received[-1].markers if m.ns in ('room', 'obstacles')]

        received.clear()  # arrays drawn before the diagnostics' room was taken
        assert harness.spin_until(lambda: bool(received) and bool(drawn()))
        walls, *obstacles = drawn()
        assert {(p.x, p.y, p.z) for p in walls.points} == {
            (x, y, z) for x in (0, size[0]) for y in (0, size[1]) for z in (0, size[2])
        }
        assert [
            (
                m.type,
                (m.pose.position.x, m.pose.position.y, m.pose.position.z),
                (m.scale.x, m.scale.y, m.scale.z),
            )
            for m in obstacles
        ] == [
            (kind, pytest.approx(centre), pytest.approx(extent))
            for kind, centre, extent in furniture
        ]
    finally:
        harness.executor.remove_node(sim)
        harness.close()
        sim.destroy_node()


def _status(name: str, values: dict[str, str], mode: str = '') -> DiagnosticArray:
    """One status; with `mode`, the avoidance controller's too (the view tracks it: a sign
    that the array was read)."""
    array = DiagnosticArray(status=[diagnostic_status(name, 0, 'autopilot', values)])
    if mode:
        array.status.append(diagnostic_status('avoidance', 0, mode, {'mode': mode}))
    return array


def test_bad_room_values_are_counted_and_the_view_keeps_drawing(context, tmp_path) -> None:
    harness = Harness(context, tmp_path, sim_node='sim', http_port=-1)
    # The simulator's diagnostics, as a probe publishes them (no simulator: nothing answers
    # the view's parameter request, so only the diagnostics can give the room).
    diagnostics = harness.probe.create_publisher(DiagnosticArray, 'diagnostics', DIAGNOSTICS)
    try:
        # No client: the view subscribes the diagnostics while the simulator's room is awaited.
        assert harness.spin_until(lambda: diagnostics.get_subscription_count() > 0)
        # Another node's status with room-like values is not the simulator's. Sent until the
        # view has read one: the view's side of the match may come after the probe's.
        gallery = sim_room_values(ROOMS['gallery'])
        assert harness.spin_until(
            lambda: (
                diagnostics.publish(_status('simulated_sensor', gallery, 'vision')),
                harness.node.modes.mode == 'vision',
            )[1]
        )
        assert harness.node.scene.room is None
        lounge = sim_room_values(ROOMS['lounge'])
        diagnostics.publish(_status('sim: simulator', {**lounge, 'obstacles': '[{"type": 7'}))
        counts = harness.node.rejections.counts
        assert harness.spin_until(lambda: counts.get('sim_room') == 1)
        assert harness.node.scene.room is None and harness.node.room_source == 'none'
        diagnostics.publish(_status('sim: simulator', lounge))
        assert harness.spin_until(lambda: harness.node.room_source == 'diagnostics')
        assert harness.node.scene.room == (5.5, 4.5, 2.5)
        assert [type(o) for o in harness.node.scene.obstacles] == [Box, Box, Box, Pillar]
        # Known, and nobody watches: the diagnostics are no longer subscribed.
        assert harness.spin_until(lambda: diagnostics.get_subscription_count() == 0)
        assert counts == {'sim_room': 1}
        values = _view_diagnostics(harness)
        assert (values['room_source'], values['rejected_sim_room']) == ('diagnostics', 1)
    finally:
        harness.close()


def test_bad_values_after_a_good_room_keep_the_room(context, tmp_path) -> None:
    harness = Harness(context, tmp_path, sim_node='sim', http_port=-1, markers=True)
    diagnostics = harness.probe.create_publisher(DiagnosticArray, 'diagnostics', DIAGNOSTICS)
    harness.probe.create_subscription(MarkerArray, 'view/markers', lambda _m: None, RELIABLE)
    try:
        # An RViz watches the markers: the diagnostics stay subscribed, the room kept current.
        assert harness.spin_until(lambda: diagnostics.get_subscription_count() > 0)
        office = _status('sim: simulator', sim_room_values(ROOMS['office']))
        assert harness.spin_until(  # sent until read (the view's side may match later)
            lambda: (diagnostics.publish(office), len(harness.node.scene.obstacles) == 5)[1]
        )
        harness.spin_until(lambda: False, timeout=0.5)  # the marker subscription reconciled
        assert diagnostics.get_subscription_count() > 0
        for bad in ({'room_height': 'high'}, {'obstacles': 'null'}):
            diagnostics.publish(_status('sim: simulator', sim_room_values(ROOMS['office'], **bad)))
        counts = harness.node.rejections.counts
        assert harness.spin_until(lambda: counts.get('sim_room') == 2)
        assert harness.node.scene.room == (6.5, 4.0, 2.5)
        assert len(harness.node.scene.obstacles) == 5
        diagnostics.publish(_status('sim: simulator', sim_room_values(ROOMS['tiled'])))
        assert harness.spin_until(lambda: harness.node.scene.room == (4.5, 3.0, 2.5))
        assert harness.node.scene.obstacles == ()  # the simulator's new, empty room
    finally:
        harness.close()


def test_a_simulator_without_room_diagnostics_is_asked_for_its_parameters(
    context, tmp_path
) -> None:
    # A simulator from before the diagnostics said the room: its parameters give it.
    older = rclpy.create_node(
        'sim',
        context=context,
        parameter_overrides=[
            Parameter(name, value=value)
            for name, value in (
                ('room_width', 3.0),
                ('room_depth', 3.5),
                ('room_height', 2.4),
                ('hfov_deg', 60.0),
                ('camera_yaw_offset_deg', 15.0),
            )
        ],
        automatically_declare_parameters_from_overrides=True,
    )
    harness = Harness(context, tmp_path, sim_node='sim', http_port=-1)
    harness.executor.add_node(older)
    diagnostics = older.create_publisher(DiagnosticArray, 'diagnostics', DIAGNOSTICS)
    try:
        assert harness.spin_until(lambda: harness.node.room_source == 'parameters')
        assert harness.node.scene.room == (3.0, 3.5, 2.4)
        assert harness.spin_until(lambda: diagnostics.get_subscription_count() > 0)
        old_style = _status(
            'sim: simulator',
            {'sim_time': '2.00', 'room_width': '3', 'room_depth': '3.5'},
            'vision',
        )
        assert harness.spin_until(  # sent until read (the view's side may match later)
            lambda: (diagnostics.publish(old_style), harness.node.modes.mode == 'vision')[1]
        )
        assert harness.node.room_source == 'parameters'  # no height: not taken from there
        assert harness.node.scene.room == (3.0, 3.5, 2.4)
        assert _view_diagnostics(harness)['room_source'] == 'parameters'
        assert harness.node.rejections.counts == {}
    finally:
        harness.executor.remove_node(older)
        harness.close()
        older.destroy_node()
