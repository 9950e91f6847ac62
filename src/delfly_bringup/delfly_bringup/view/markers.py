"""The live view's scene (view.geometry.SceneModel) as visualization_msgs/MarkerArray, for RViz
and foxglove_bridge users. Message classes only (no rclpy node); unit-tested directly."""

from __future__ import annotations

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from delfly_bringup.view.geometry import (
    NEAR_COLOUR,
    OBSTACLE_ALPHA,
    OBSTACLE_COLOURS,
    REGION_COLOURS,
    SceneModel,
    ray_end,
    room_edges,
)

NAMESPACES = ('trajectory', 'rays', 'near_collisions', 'room', 'obstacles')


def _rgba(rgb: tuple[float, float, float], alpha: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))


def _point(p: tuple[float, float, float]) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _marker(namespace: str, kind: int, frame_id: str, stamp: Time, scale: float) -> Marker:
    marker = Marker()
    marker.header.frame_id = frame_id
    marker.header.stamp = stamp
    marker.ns = namespace
    marker.id = 0
    marker.type = kind
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = scale
    return marker


def scene_markers(scene: SceneModel, stamp_ns: int, frame_id: str) -> MarkerArray:
    """One marker per namespace: the trajectory (LINE_STRIP), the estimate rays (LINE_LIST,
    coloured per region), the near collisions (SPHERE_LIST) and the room (LINE_LIST) when known.
    Each keeps id 0 in its namespace, so a new array replaces the old one in RViz. The room's
    furniture is namespace `obstacles`, a CUBE per box and a CYLINDER per pillar, id i for the
    room's obstacle i (a room is flown with the same furniture throughout)."""
    stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    markers = []
    trajectory = _marker('trajectory', Marker.LINE_STRIP, frame_id, stamp, 0.02)
    trajectory.color = _rgba((0.3, 0.9, 0.4))
    trajectory.points = [_point(p) for p in scene.trajectory]
    markers.append(trajectory)
    rays = _marker('rays', Marker.LINE_LIST, frame_id, stamp, 0.03)
    rays.color = _rgba((1.0, 1.0, 1.0))
    if scene.pose is not None:
        start = (scene.pose.x, scene.pose.y, scene.pose.z)
        for ray in scene.rays.values():
            rays.points.extend([_point(start), _point(ray_end(scene.pose, ray))])
            rays.colors.extend([_rgba(REGION_COLOURS[ray.region])] * 2)
    markers.append(rays)
    near = _marker('near_collisions', Marker.SPHERE_LIST, frame_id, stamp, 0.08)
    near.color = _rgba(NEAR_COLOUR)
    near.points = [_point(p) for p in scene.near_collisions]
    markers.append(near)
    if scene.room is not None:
        room = _marker('room', Marker.LINE_LIST, frame_id, stamp, 0.02)
        room.color = _rgba((0.8, 0.8, 0.8))
        room.points = [_point(p) for edge in room_edges(*scene.room) for p in edge]
        markers.append(room)
    for index, solid in enumerate(scene.solids()):
        kind = Marker.CUBE if solid.kind == 'box' else Marker.CYLINDER
        marker = _marker('obstacles', kind, frame_id, stamp, 1.0)
        marker.id = index
        marker.pose.position = _point(solid.centre)
        marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in solid.size)
        marker.color = _rgba(OBSTACLE_COLOURS[solid.kind], OBSTACLE_ALPHA)
        markers.append(marker)
    return MarkerArray(markers=markers)
