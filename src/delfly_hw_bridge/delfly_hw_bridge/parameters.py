"""The bridge node's parameters as one table, and the core configurations built from them.

Each parameter is declared once (typed default, description, validator) by
`delfly_runtime.params.ParameterTable`; `check_parameters` validates a whole set the
way the link and the command shaper will use it, so a bad value is refused at start (one
line, EXIT_CONFIG) or in a parameter update, never half-applied. config/bridge.yaml lists
the same parameters with the same defaults (a test keeps them equal). The defaults of the
command limits and the link come from the core's own dataclasses (CommandLimits,
LinkConfig), so they are written down once.
"""

from __future__ import annotations

from dataclasses import MISSING, fields
from typing import Any

from delfly_runtime.latched import DEFAULT_REPEAT_PERIOD_S, REPEAT_DESCRIPTION
from delfly_runtime.params import ParamSpec, non_empty, non_negative, one_of, positive

from .mavlink.command import CommandLimits
from .mavlink.link import LinkConfig


def _link(name: str, default: Any, description: str, validate: Any = None) -> ParamSpec:
    """A parameter fixed at start (the link, commanding mode, what the board sends)."""
    return ParamSpec(name, default, description, validate, read_only=True)


_LIMITS = CommandLimits()
_LINK = {f.name: f.default for f in fields(LinkConfig) if f.default is not MISSING}


def _limit(name: str, description: str) -> ParamSpec:
    """A command limit with CommandLimits' default (changeable at run time)."""
    return ParamSpec(name, getattr(_LIMITS, name), description)


def _link_field(name: str, description: str, default: Any = MISSING) -> ParamSpec:
    """A link parameter with LinkConfig's default unless the bridge's differs (read-only)."""
    return _link(name, _LINK[name] if default is MISSING else default, description)


# Command limits: changeable at run time, validated together by CommandLimits.validate().
LIMIT_PARAMETERS = (
    _limit('min_linear_x', 'lowest forward speed commanded, m/s (the DelFly cannot reverse)'),
    _limit('max_linear_x', 'cmd_vel linear.x is clamped to this, m/s; full stick/pitch here'),
    _limit('max_angular_z', 'cmd_vel angular.z is clamped to +-this, rad/s; full yaw stick'),
    _limit('max_linear_accel', 'slew limit of the forward speed setpoint, m/s^2'),
    _limit('max_angular_accel', 'slew limit of the yaw rate setpoint, rad/s^2'),
    _limit('cmd_timeout', 'cmd_vel older than this (s) is stale: safe stop, then silence'),
    _limit('hover_thrust', 'thrust 0..1 sent with every setpoint and the safe stop'),
    _limit('max_pitch', 'nose-down pitch (rad) at max_linear_x in attitude_target mode'),
    _limit('stop_repeats', 'neutral setpoints sent on a safe stop'),
)
_LIMIT_NAMES = tuple(spec.name for spec in LIMIT_PARAMETERS)

PARAMS = (
    _link(
        'link',
        'udpin:0.0.0.0:14550',
        'udpin:H:P, udpout:H:P, tcp:H:P, serial:DEVICE:BAUD',
        non_empty,
    ),
    _link_field('system_id', 'our MAVLink system id'),
    _link_field('component_id', 'our MAVLink component id'),
    _link_field('target_system', 'vehicle system id; other systems are ignored'),
    _link_field(
        'heartbeat_component',
        'component whose heartbeat supervises the link (0: any component of the vehicle)',
        default=1,  # the vehicle's autopilot (MAV_COMP_ID_AUTOPILOT1); LinkConfig's is 0
    ),
    _link_field('heartbeat_timeout', 'link is lost after this long without a heartbeat, s'),
    _link_field('reconnect_interval', 're-open/re-bind period while lost, s'),
    _link(
        'signing_key_file',
        '',
        'file with the 32-byte MAVLink 2 signing key (raw or hex); empty: no signing',
    ),
    _link_field('signing_link_id', 'link id used in outbound signatures'),
    _link(
        'command_mode',
        'manual_control',
        'manual_control | attitude_target',
        one_of('manual_control', 'attitude_target'),
    ),
    _link('command_rate_hz', 20.0, 'setpoint send rate, Hz', positive),
    *LIMIT_PARAMETERS,
    ParamSpec('camera_frame_id', 'camera', 'frame of camera/image_raw'),
    ParamSpec('proximity_frame_id', 'proximity', 'frame of proximity'),
    ParamSpec('odom_frame_id', 'odom', 'odom header frame (ENU)'),
    ParamSpec('base_frame_id', 'base_link', 'odom child frame (FLU)'),
    ParamSpec('proximity_fov', 0.17, 'field of view when the sensor reports none, rad'),
    _link(
        'dictionary_file',
        '',
        'texton dictionary file the camera board uses; its fingerprint and bin count are '
        'read at start and every histogram is checked against them',
    ),
    _link('announce_period', DEFAULT_REPEAT_PERIOD_S, REPEAT_DESCRIPTION, non_negative),
    _link(
        'dictionary_id',
        '',
        'expected dictionary fingerprint when no dictionary_file is given; empty: take '
        'the fingerprint the camera board sends',
    ),
    _link(
        'odom_fallback_after',
        1.0,
        'no LOCAL_POSITION_NED for this long (s): odom from VFR_HUD, then ATTITUDE only',
    ),
    _link(
        'stamp_source',
        'vehicle',
        'vehicle: odom/proximity stamped from time_boot_ms mapped to ROS time; '
        'arrival: stamped on arrival',
        one_of('vehicle', 'arrival'),
    ),
    _link(
        'histogram_regions', ['full', 'front', 'left'], 'regions the camera board sends per frame'
    ),
    _link('image_timeout', 1.0, 'an image transfer older than this is dropped, s'),
)


def command_limits(values: dict[str, Any]) -> CommandLimits:
    """The command limits of a parameter set; ValueError when they do not fit together."""
    limits = CommandLimits(
        **{name: float(values[name]) for name in _LIMIT_NAMES if name != 'stop_repeats'},
        stop_repeats=int(values['stop_repeats']),
    )
    limits.validate()
    return limits


def link_config(values: dict[str, Any], signing_key: bytes | None = None) -> LinkConfig:
    """The link configuration of a parameter set; ValueError when MAVLink cannot use it."""
    config = LinkConfig(
        url=values['link'],
        system_id=values['system_id'],
        component_id=values['component_id'],
        target_system=values['target_system'],
        heartbeat_component=values['heartbeat_component'],
        heartbeat_timeout=values['heartbeat_timeout'],
        reconnect_interval=values['reconnect_interval'],
        signing_key=signing_key,
        signing_link_id=values['signing_link_id'],
    )
    config.validate()
    return config


def check_parameters(values: dict[str, Any]) -> str | None:
    """Cross-parameter rules (the link and the command limits), as an error text or None."""
    try:
        link_config(values)
        command_limits(values)
    except (ValueError, TypeError) as exc:
        return str(exc)
    return None
