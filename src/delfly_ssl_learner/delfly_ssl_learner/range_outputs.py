"""Each region's estimate as a `sensor_msgs/Range` on `distance/range/<region>` (nav2's range
layer, RViz, planners that take range sensors), for the learner node. Where a region looks
is the core's (core.range_views); this part owns the publishers, made when a region first
has an estimate, reliable so that best-effort (nav2) and reliable subscribers (RViz) match."""

from __future__ import annotations

import math
from typing import Any

from delfly_runtime.params import ParameterTable
from delfly_runtime.qos import RELIABLE
from rclpy.node import Node
from sensor_msgs.msg import Range
from std_msgs.msg import Header

from .core.online import FrameEstimates
from .core.range_views import RegionView, range_frame, range_reading, region_views


class RangeOutputs:
    """The Range publishers of one learner node and where each camera's regions look."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.publishers: dict[str, Any] = {}
        self._views: dict[str, dict[str, RegionView]] = {}  # by camera frame
        self.published = 0

    def forget_views(self) -> None:
        """Work the views out again (camera_fov or front_split changed)."""
        self._views.clear()

    def view(self, camera_frame: str, region: str, params: ParameterTable) -> RegionView:
        """Where a region of this camera looks (a region the split does not know: the whole
        image, as `full`)."""
        views = self._views.get(camera_frame)
        if views is None:
            views = self._views[camera_frame] = region_views(
                params['front_split'], params['camera_fov'], camera_frame
            )
            described = ', '.join(
                f'{v.frame_id} yaw {math.degrees(v.yaw):+.1f} deg, field of view '
                f'{math.degrees(v.field_of_view):.1f} deg'
                for v in views.values()
            )
            self.node.get_logger().info(
                f'Range outputs on distance/range/<region>, frames relative to '
                f'{camera_frame or "camera"}: {described}'
            )
        found = views.get(region)
        if found is None:
            whole = views['full']
            found = views[region] = RegionView(
                region, range_frame(camera_frame, region), whole.yaw, whole.field_of_view
            )
        return found

    def publish(self, header: Header, frame: FrameEstimates, params: ParameterTable) -> None:
        """One Range per trained region of a frame (an untrained one has no reading:
        REP-117 would call NaN an error)."""
        raw = params['range_estimate'] == 'raw'
        max_range = float(params['max_label_distance'])
        for estimate in frame.estimates:
            reading = range_reading(
                estimate.distance if raw else estimate.distance_filtered, max_range
            )
            if reading is None:
                continue
            view = self.view(header.frame_id, estimate.region, params)
            publisher = self.publishers.get(estimate.region)
            if publisher is None:
                publisher = self.publishers[estimate.region] = self.node.create_publisher(
                    Range, f'distance/range/{estimate.region}', RELIABLE
                )
            out = Range()
            out.header.stamp = header.stamp
            out.header.frame_id = view.frame_id
            out.radiation_type = Range.INFRARED  # light, as a camera sees it
            out.field_of_view = float(view.field_of_view)
            out.min_range = 0.0
            out.max_range = max_range
            out.range = float(reading)
            publisher.publish(out)
            self.published += 1
