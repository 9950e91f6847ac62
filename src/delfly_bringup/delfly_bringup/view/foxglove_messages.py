"""The live view's plans (view.geometry) as Foxglove messages (foxglove-sdk, protobuf-encoded).

Foxglove draws ImageAnnotations over an image with the same timestamp, SceneUpdate entities
in its 3D panel and Log messages in its Log panel; no rclpy here, unit-tested directly.
"""

from __future__ import annotations

import math

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    ImageAnnotations,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point2,
    Point3,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextAnnotation,
    Timestamp,
    Vector3,
)

from delfly_bringup.view.geometry import (
    NEAR_COLOUR,
    OBSTACLE_ALPHA,
    OBSTACLE_COLOURS,
    REGION_COLOURS,
    ImagePlan,
    SceneModel,
    Solid,
    room_edges,
)

WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
SHADE = Color(r=0.0, g=0.0, b=0.0, a=0.55)


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def _colour(rgb: tuple[float, float, float], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def image_annotations(plan: ImagePlan, stamp_ns: int) -> ImageAnnotations:
    """The split line, each region's outline, estimate bar and estimate text.

    Points: one split line, then per region an outline and a bar (2 + 2 × regions); texts:
    one per region. Foxglove pairs them with the image of the same stamp.
    """
    stamp = timestamp(stamp_ns)
    h = float(plan.height)
    points = [
        PointsAnnotation(
            timestamp=stamp,
            type=PointsAnnotationType.LineList,
            points=[Point2(x=plan.split_x, y=0.0), Point2(x=plan.split_x, y=h)],
            outline_color=WHITE,
            thickness=1.5,
        )
    ]
    texts = []
    for label in plan.labels:
        rgb = REGION_COLOURS[label.region]
        inset = 1.0
        corners = [
            (label.x0 + inset, inset),
            (label.x1 - inset, inset),
            (label.x1 - inset, h - inset),
            (label.x0 + inset, h - inset),
        ]
        points.append(
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotationType.LineLoop,
                points=[Point2(x=x, y=y) for x, y in corners],
                outline_color=_colour(rgb),
                thickness=1.0,
            )
        )
        bar_right = label.x0 + 3.0 + label.bar * (label.x1 - label.x0 - 6.0)
        points.append(
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotationType.LineList,
                points=[Point2(x=label.x0 + 3.0, y=h - 5.0), Point2(x=bar_right, y=h - 5.0)],
                outline_color=_colour(rgb),
                thickness=4.0,
            )
        )
        texts.append(
            TextAnnotation(
                timestamp=stamp,
                position=Point2(x=label.x0 + 3.0, y=12.0),
                text=label.text,
                font_size=10.0,
                text_color=WHITE,
                background_color=SHADE,
            )
        )
    return ImageAnnotations(points=points, texts=texts)


def _point(p: tuple[float, float, float]) -> Point3:
    return Point3(x=p[0], y=p[1], z=p[2])


def _yaw_pose(x: float, y: float, z: float, yaw: float) -> Pose:
    return Pose(
        position=Vector3(x=x, y=y, z=z),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw)),
    )


def _vector(v: tuple[float, float, float]) -> Vector3:
    return Vector3(x=v[0], y=v[1], z=v[2])


def obstacle_entity(solids: list[Solid], stamp: Timestamp, frame_id: str) -> SceneEntity:
    """The furniture as one entity: a cube per box, a cylinder per pillar."""
    cubes, cylinders = [], []
    for solid in solids:
        pose = _yaw_pose(*solid.centre, 0.0)
        colour = _colour(OBSTACLE_COLOURS[solid.kind], OBSTACLE_ALPHA)
        if solid.kind == 'box':
            cubes.append(CubePrimitive(pose=pose, size=_vector(solid.size), color=colour))
        else:
            cylinders.append(
                CylinderPrimitive(
                    pose=pose,
                    size=_vector(solid.size),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=colour,
                )
            )
    return SceneEntity(
        timestamp=stamp, frame_id=frame_id, id='obstacles', cubes=cubes, cylinders=cylinders
    )


def scene_update(scene: SceneModel, stamp_ns: int, frame_id: str) -> SceneUpdate:
    """Entities `room` and `obstacles` (when the room is known; an empty room's `obstacles`
    has no primitives, so it replaces the furniture of a room drawn before), `trajectory`,
    `rays` and `near_collisions`.

    Each entity keeps its id, so every update replaces the previous one in Foxglove.
    """
    stamp = timestamp(stamp_ns)
    entities = []
    if scene.room is not None:
        edges = room_edges(*scene.room)
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=frame_id,
                id='room',
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineList,
                        thickness=0.02,
                        points=[_point(p) for edge in edges for p in edge],
                        color=Color(r=0.8, g=0.8, b=0.8, a=1.0),
                    )
                ],
            )
        )
        entities.append(obstacle_entity(scene.solids(), stamp, frame_id))
    if len(scene.trajectory) >= 2:
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=frame_id,
                id='trajectory',
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        thickness=0.02,
                        points=[_point(p) for p in scene.trajectory],
                        color=Color(r=0.3, g=0.9, b=0.4, a=1.0),
                    )
                ],
            )
        )
    if scene.pose is not None:
        pose = scene.pose
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=frame_id,
                id='rays',
                arrows=[
                    ArrowPrimitive(
                        pose=_yaw_pose(pose.x, pose.y, pose.z, ray.yaw),
                        shaft_length=max(ray.length - 0.08, 0.01),
                        shaft_diameter=0.02,
                        head_length=0.08,
                        head_diameter=0.06,
                        color=_colour(REGION_COLOURS[ray.region]),
                    )
                    for ray in scene.rays.values()
                ],
            )
        )
    if scene.near_collisions:
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=frame_id,
                id='near_collisions',
                spheres=[
                    SpherePrimitive(
                        pose=_yaw_pose(*p, 0.0),
                        size=Vector3(x=0.08, y=0.08, z=0.08),
                        color=_colour(NEAR_COLOUR),
                    )
                    for p in scene.near_collisions
                ],
            )
        )
    return SceneUpdate(entities=entities)


def event_log(text: str, stamp_ns: int, name: str, warning: bool = False) -> Log:
    """A Log message for the Log panel (near collisions, controller mode changes)."""
    return Log(
        timestamp=timestamp(stamp_ns),
        level=LogLevel.Warning if warning else LogLevel.Info,
        message=text,
        name=name,
    )
