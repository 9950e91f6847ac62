"""Where each region looks, as a range sensor (core.range_views), without ROS."""

import math

import pytest
from delfly_ssl_learner.core.errors import ConfigurationError
from delfly_ssl_learner.core.histogram import RegionSpec
from delfly_ssl_learner.core.range_views import range_reading, region_view, region_views

pytestmark = pytest.mark.unit


def test_the_delflys_split_gives_a_front_sensor_right_of_the_camera_axis():
    views = region_views(0.5, math.radians(60.0), 'camera')
    full, front, left = views['full'], views['front'], views['left']
    assert (full.frame_id, front.frame_id, left.frame_id) == (
        'camera_full',
        'camera_front',
        'camera_left',
    )
    assert full.yaw == 0.0 and full.field_of_view == pytest.approx(math.radians(60.0))
    # Pinhole: the right half spans 0..-30 degrees, its centre column lies at -16.1 degrees
    # (not -15: the columns are evenly spaced in tan, not in angle).
    assert front.field_of_view == pytest.approx(math.radians(30.0))
    assert math.degrees(front.yaw) == pytest.approx(
        -math.degrees(math.atan(0.5 * math.tan(math.radians(30))))
    )
    assert left.yaw == pytest.approx(-front.yaw)
    # Another split: the front strip widens and turns towards the axis.
    wide = region_views(0.3, math.radians(60.0))['front']
    assert wide.field_of_view > front.field_of_view and wide.yaw > front.yaw


def test_bad_lenses_and_strips_are_configuration_errors():
    with pytest.raises(ConfigurationError, match='camera_fov'):
        region_view(RegionSpec('full', 0.0, 1.0), math.pi, 'camera')
    with pytest.raises(ConfigurationError, match='front_split'):
        region_views(1.0, 1.0)


def test_a_reading_lies_within_the_sensors_range_and_nan_is_none():
    assert range_reading(1.5, 5.0) == 1.5
    assert range_reading(-0.2, 5.0) == 0.0
    assert range_reading(9.0, 5.0) == 5.0
    assert range_reading(math.nan, 5.0) is None
    assert range_reading(math.inf, 5.0) is None
