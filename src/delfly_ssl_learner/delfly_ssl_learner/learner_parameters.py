"""The learner node's parameter table and what the node makes of its values: the core's
OnlineConfig, heading detector and file policy, and who learns (saved into each model file).
Apart from the node so that the table can be read (`--help`, the launcher's checks, the
config-file tests) and the node module stays about the node: messages, publishers, wiring."""

from __future__ import annotations

import math
import os
import socket
from typing import Any

from delfly_runtime.params import (
    ParamSpec,
    at_least,
    non_empty,
    non_negative,
    one_of,
    positive,
)

from .core.heading import HeadingChangeDetector
from .core.learners import ALL_LEARNER_PARAMETERS, LEARNER_KINDS, learner_parameters
from .core.model_store import DEFAULT_MODEL_FILE
from .core.online import OnlineConfig
from .core.range_views import DEFAULT_CAMERA_FOV
from .core.session import FilePolicy

# Defaults are the core's (OnlineConfig, the learners, the heading detector), never copies.
_ONLINE = OnlineConfig()
_HEADING = HeadingChangeDetector()

PARAMS = (
    ParamSpec(
        'learner', _ONLINE.learner, f'one of {", ".join(LEARNER_KINDS)}', one_of(*LEARNER_KINDS)
    ),
    # The learners' parameters, ranges and descriptions are their table's (core.learners).
    *(
        ParamSpec(p.name, p.default, p.description, p.problem, not p.run_time, p.range)
        for p in ALL_LEARNER_PARAMETERS
    ),
    ParamSpec(
        'buffer_size',
        _ONLINE.buffer_size,
        'frames kept for retrograde labelling',
        at_least(1),
        True,
    ),
    ParamSpec(
        'default_speed',
        _ONLINE.default_speed,
        'speed for labelling without odometry, m/s',
        positive,
    ),
    ParamSpec(
        'speed_source',
        'odom' if _ONLINE.use_odometry_speed else 'constant',
        'odom: integrate odometry speeds when fresh (else default_speed); constant',
        one_of('odom', 'constant'),
        True,
    ),
    ParamSpec(
        'max_label_distance',
        _ONLINE.max_label_distance,
        'labels beyond this are dropped, m',
        positive,
    ),
    ParamSpec(
        'filter_time_constant',
        _ONLINE.filter_time_constant_s,
        'low-pass filter of estimates, s (its lag costs the avoidance controller v * tau)',
        non_negative,
    ),
    ParamSpec(
        'filter_follows_motion',
        _ONLINE.filter_follows_motion,
        'the filtered estimate shrinks at the forward speed between frames and restarts at a '
        'heading change (false: a plain low-pass, which lags every approach)',
        None,
    ),
    ParamSpec(
        'correlation_window',
        _ONLINE.correlation_window_s,
        'running correlation window, s',
        positive,
    ),
    ParamSpec(
        'correlation_region',
        _ONLINE.correlation_region,
        'region compared with ground truth',
        None,
    ),
    ParamSpec(
        'heading_change_yaw',
        _HEADING.yaw_threshold,
        'yaw (rad) away from the straight segment that counts as a heading change',
        positive,
    ),
    ParamSpec(
        'heading_change_rate',
        _HEADING.rate_threshold,
        'yaw rate (rad/s, odom or cmd_vel) that counts as a heading change',
        positive,
    ),
    ParamSpec(
        'trigger_approach_readings',
        _ONLINE.trigger_approach_readings,
        'finite proximity readings within trigger_approach_window before a near collision for '
        'it to teach (a real obstacle is seen coming, a spike is not); 0: no check (a binary '
        'sensor)',
        at_least(0),
    ),
    ParamSpec(
        'trigger_approach_window',
        _ONLINE.trigger_approach_window_s,
        's before a near collision in which its approach must be seen',
        positive,
    ),
    ParamSpec(
        'trigger_max_closing_speed',
        _ONLINE.trigger_max_closing_speed,
        'm/s: the range cannot fall faster between the last reading and the near collision',
        positive,
    ),
    ParamSpec(
        'trigger_doubt_distance',
        _ONLINE.trigger_doubt_distance,
        'm: a near collision does not teach while the trained learner confidently estimates at '
        'least this far (0: off)',
        non_negative,
    ),
    ParamSpec(
        'trigger_doubt_spread',
        _ONLINE.trigger_doubt_spread,
        "m: the neighbours' label spread below which the learner counts as confident",
        non_negative,
    ),
    ParamSpec(
        'trigger_doubt_samples',
        _ONLINE.trigger_doubt_samples,
        "training samples before the learner's estimates can refuse a near collision",
        at_least(0),
    ),
    ParamSpec(
        'dictionary_id',
        '',
        'fingerprint of the texton dictionary histograms must be made with; empty: the '
        'fingerprint of dictionary_file, or else the latched textons/dictionary announcement',
        None,
        True,
    ),
    ParamSpec(
        'dictionary_file',
        '',
        'texton dictionary file whose fingerprint and number of textons are expected; empty: '
        'dictionary_id or textons/dictionary',
        None,
        True,
    ),
    ParamSpec(
        'model_directory',
        '~/.local/share/delfly_ssl/models',
        'model files live here; service paths are confined to its <vehicle> folder (read-only '
        'after start)',
        non_empty,
        True,
    ),
    ParamSpec(
        'model_file',
        DEFAULT_MODEL_FILE,
        'model file relative to model_directory; {vehicle} (the namespace, default for /), '
        '{learner} and {dictionary} are filled in (read-only after start)',
        non_empty,
        True,
    ),
    ParamSpec('autoload', True, 'load the model file when the dictionary becomes known'),
    ParamSpec(
        'lockstep',
        False,
        "the simulator's lockstep (docs/lockstep.md): near collisions learned in turn with the "
        'frames (not on a thread of their own), and each histogram array without estimates '
        'answered on distance/skipped (std_msgs/Header)',
        None,
        True,
    ),
    ParamSpec('autosave', True, 'save the model file after changes and at shutdown'),
    ParamSpec('autosave_period', 5.0, 'seconds (wall) after a change before saving', positive),
    ParamSpec(
        'range_outputs',
        True,
        "publish each region's estimate as sensor_msgs/Range on distance/range/<region> too "
        "(nav2's range layer, RViz), in the frame <camera frame>_<region>",
        None,
        True,
    ),
    ParamSpec(
        'range_estimate',
        'filtered',
        'the estimate the Range outputs carry: filtered (distance_filtered) or raw',
        one_of('filtered', 'raw'),
    ),
    ParamSpec(
        'camera_fov',
        DEFAULT_CAMERA_FOV,
        "horizontal field of view of the camera, rad (the Range outputs' directions and "
        'fields of view; 60 degrees for the DelFly)',
        lambda v: None if 0.0 < v < math.pi else f'must lie within (0, pi) rad, got {v}',
    ),
    ParamSpec(
        'front_split',
        0.5,
        "the histogram node's front_split: where `left` ends and `front` begins, a fraction "
        "of the image width (the Range outputs' directions)",
        lambda v: None if 0.0 < v < 1.0 else f'must lie within (0, 1), got {v}',
    ),
    ParamSpec('status_period', 1.0, 'learner/status period, s (node clock)', positive, True),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)

_ONLINE_FIELDS = {
    'buffer_size': 'buffer_size',
    'default_speed': 'default_speed',
    'max_label_distance': 'max_label_distance',
    'filter_time_constant': 'filter_time_constant_s',
    'filter_follows_motion': 'filter_follows_motion',
    'correlation_window': 'correlation_window_s',
    'correlation_region': 'correlation_region',
    'trigger_approach_readings': 'trigger_approach_readings',
    'trigger_approach_window': 'trigger_approach_window_s',
    'trigger_max_closing_speed': 'trigger_max_closing_speed',
    'trigger_doubt_distance': 'trigger_doubt_distance',
    'trigger_doubt_spread': 'trigger_doubt_spread',
    'trigger_doubt_samples': 'trigger_doubt_samples',
}


# The node's parameter of each core setting, for the session's log lines.
PARAMETER_OF = {field: name for name, field in _ONLINE_FIELDS.items()}


def online_config(values: dict[str, Any]) -> OnlineConfig:
    """The core's configuration for the node's parameters."""
    kind = values['learner']
    config = OnlineConfig(
        learner=kind,
        learner_parameters=learner_parameters(kind, values),  # those this kind takes
        use_odometry_speed=values['speed_source'] == 'odom',
        **{field: values[name] for name, field in _ONLINE_FIELDS.items()},
    )
    config.validate()
    return config


def heading_detector(values: dict[str, Any]) -> HeadingChangeDetector:
    """The heading-change detector of the node's parameters."""
    return HeadingChangeDetector(values['heading_change_yaw'], values['heading_change_rate'])


def file_policy(values: dict[str, Any]) -> FilePolicy:
    """When the session reads and writes model files, from the node's parameters."""
    return FilePolicy(values['autoload'], values['autosave'], values['autosave_period'])


def learner_origin(node: str) -> dict[str, str]:
    """Who learns (saved into every model file, shown when another learner reuses it or is
    refused its folder): the node, the graph the launcher started it in (DELFLY_GRAPH), the
    ROS domain and the host."""
    return {
        'node': node,
        'graph': os.environ.get('DELFLY_GRAPH', ''),
        'ros_domain': os.environ.get('ROS_DOMAIN_ID', '0') or '0',
        'host': socket.gethostname(),
    }
