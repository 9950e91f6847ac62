"""A recorded flight (a rosbag2 bag: MCAP or sqlite3) as arrays, for reports and evaluation.

No rclpy: messages are decoded with rosbags' typestore (delfly_ssl_msgs registered from
their .msg files by delfly_sim_bridge.bag), so a ground station without a ROS graph, or a
CI job, can read flight logs. Topic names are matched without their namespace, so a log
recorded under `/delfly1` reads the same as one recorded at the root. Topics of another
serialization format than CDR are left out, each with a warning.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from delfly_sim_bridge.bag.reader import BagReader, BagReadError
from delfly_sim_bridge.bag.typestore import make_typestore
from delfly_sim_bridge.sim.obstacles import Obstacle, ObstacleError, parse_described
from delfly_ssl_learner.core.heading import HeadingChangeDetector, yaw_of
from delfly_ssl_learner.core.histogram import image_from_buffer
from delfly_ssl_learner.core.pipeline import heading_changes

from delfly_bringup.errors import BringupError

IMAGE_TYPE = 'sensor_msgs/msg/Image'


class FlightLogError(BringupError, RuntimeError):
    """The file is not a readable flight log."""


def stamp_of(message: Any) -> float:
    """Header stamp in seconds."""
    seconds: float = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
    return seconds


def topic_suffix(topic: str, suffix: str) -> bool:
    """`/delfly1/ground_truth/range` matches `ground_truth/range`."""
    return topic.rstrip('/') == '/' + suffix or topic.endswith('/' + suffix)


# The simulator's lockstep figures (sim/lockstep.py) a report carries.
LOCKSTEP_KEYS = (
    'lockstep_answers',
    'lockstep_timeouts',
    'lockstep_late_answers',
    'lockstep_wait_ms_mean',
    'lockstep_wait_ms_max',
)


@dataclass(frozen=True)
class FlightTopics:
    """The topics a flight's inputs were recorded on (matched without their namespace): the
    project's names by default, a rover's own ones for `delfly evaluate --image-topic ...`."""

    image: str = 'camera/image_raw'
    range: str = 'proximity'
    odom: str = 'odom'
    truth: str = 'ground_truth/range'


@dataclass(frozen=True)
class ContactEvent:
    """One contact and the moment before it, as the closed loop had it: why a flight touched.

    `range_ahead` is the true distance along the flight direction at the contact frame: about
    the collision radius when the vehicle flew into what it touched, more when its body
    brushed something beside its path (which neither the range sensor's beam nor, on the
    right, the camera sees)."""

    stamp: float
    touched: str  # 'wall' or the obstacle's label
    x: float
    y: float
    heading_deg: float
    behaviour: str  # the controller's behaviour at the contact frame
    front: float  # the estimates the controller steered by (NaN: none)
    left: float
    range_ahead: float
    since_near_collision: float | None  # s since the last near collision (None: none yet)

    BESIDE_PATH_M = 0.2  # range ahead above this: brushed beside the path, not flown into

    @property
    def beside_path(self) -> bool:
        """Whether the body brushed something beside the path (not met along the heading)."""
        return self.range_ahead > self.BESIDE_PATH_M

    def as_dict(self) -> dict[str, Any]:
        """Plain data (closed_loop.json)."""
        return {
            'stamp': self.stamp,
            'touched': self.touched,
            'x': self.x,
            'y': self.y,
            'heading_deg': self.heading_deg,
            'behaviour': self.behaviour,
            'front': None if math.isnan(self.front) else self.front,
            'left': None if math.isnan(self.left) else self.left,
            'range_ahead': self.range_ahead,
            'beside_path': self.beside_path,
            'since_near_collision': self.since_near_collision,
        }


@dataclass
class FlightLog:
    """The series a report or an offline evaluation needs, each sorted by stamp."""

    path: Path
    proximity: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))  # t, r, min, max
    ground_truth: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # t, range
    trajectory: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))  # t, x, y, yaw
    speeds: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # t, m/s (odom)
    odometry: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))  # t, m/s, yaw, rate
    heading_changes: np.ndarray = field(default_factory=lambda: np.empty(0))  # as the pipeline
    near_collisions: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # t, d
    estimates: dict[str, np.ndarray] = field(default_factory=dict)  # region: t, raw, filtered
    status: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))  # t, samples, nc, r
    wall_contacts: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # t, count
    # of which with obstacles (t, count; only a furnished room's diagnostics have it)
    obstacle_contacts: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    # Each contact as the in-process loop saw it (ContactEvent: what was touched, how the
    # controller was steering, its estimates); a bag has the counts only.
    contact_events: list[ContactEvent] = field(default_factory=list)
    room: tuple[float, float] | None = None  # width, depth (m): the simulator's diagnostics
    # The estimates' age at the controller (its clock minus their image's stamp), mean and
    # largest over the flight, ms: the avoidance node's last diagnostics (None: none recorded).
    estimate_age_ms: tuple[float, float] | None = None
    obstacles: tuple[Obstacle, ...] = ()  # the room's furniture: the simulator's diagnostics
    # A lockstep flight's answers, timeouts and waits (the simulator's last diagnostics).
    lockstep: dict[str, float] | None = None
    learner: str = ''
    dictionary: dict[str, Any] = field(default_factory=dict)  # the last textons/dictionary
    image_count: int = 0
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        """Seconds covered by ground truth or trajectory (0 when neither was recorded)."""
        for series in (self.ground_truth, self.trajectory, self.proximity):
            if len(series):
                return float(series[-1, 0] - series[0, 0])
        return 0.0


class FlightLogReader:
    """Reads a bag once into a FlightLog; images can be streamed on demand."""

    def __init__(
        self,
        path: str | Path,
        headings: HeadingChangeDetector | None = None,
        topics: FlightTopics | None = None,
    ) -> None:
        self.path = Path(path)
        # Given topics are required (an image topic that is not there is an error); without
        # them every image topic of the log is read, as before.
        self.topics = topics or FlightTopics()
        self._image_topic = topics.image if topics is not None else None
        try:
            self.reader = BagReader(self.path)
        except BagReadError as exc:
            raise FlightLogError(str(exc)) from exc
        self.typestore = make_typestore()
        self.foreign = {t: f for t, f in self.reader.formats.items() if f != 'cdr'}
        # The learner node's rule (the pipeline's, and its defaults) for heading_changes.
        self.headings = headings or HeadingChangeDetector()

    def _decode(self, data: bytes, typename: str) -> Any:
        return self.typestore.deserialize_cdr(data, typename)

    def images(self, topic: str | None = None) -> Iterator[tuple[float, np.ndarray, str]]:
        """(stamp, pixels, encoding) of every camera image, in recorded order.

        topic: only this image topic (matched without namespace, as `camera/image_raw`).
        """
        named = topic is None and self._image_topic is not None  # the reader's own topic
        topic = topic or self._image_topic
        topics = [
            t
            for t, kind in self.reader.topics.items()
            if kind == IMAGE_TYPE
            and t not in self.foreign
            and (topic is None or topic_suffix(t, topic.strip('/')))
        ]
        if named and not topics:
            found = [t for t, kind in self.reader.topics.items() if kind == IMAGE_TYPE]
            raise FlightLogError(
                f'{self.path}: no image topic {topic} (its image topics: '
                f'{", ".join(found) or "none"})'
            )
        for message in self.reader.messages(topics):
            image = self._decode(message.data, message.typename)
            pixels = image_from_buffer(
                image.data, image.height, image.width, image.step, image.encoding
            )
            yield stamp_of(image), pixels, image.encoding

    def read(self) -> FlightLog:
        """Every non-image series of the log."""
        log = FlightLog(self.path, truncated=self.reader.truncated)
        log.warnings = list(self.reader.warnings) + [
            f'{topic}: serialization format {fmt!r} is not CDR; not read'
            for topic, fmt in self.foreign.items()
        ]
        rows: dict[str, list[tuple[float, ...]]] = {
            name: []
            for name in (
                'proximity',
                'truth',
                'trajectory',
                'odometry',
                'near',
                'status',
                'contacts',
                'obstacle_contacts',
            )
        }
        estimates: dict[str, list[tuple[float, ...]]] = {}
        handlers: list[tuple[str, Callable[[Any], None]]] = []

        def on_proximity(msg: Any) -> None:
            rows['proximity'].append((stamp_of(msg), msg.range, msg.min_range, msg.max_range))

        def on_truth(msg: Any) -> None:
            rows['truth'].append((stamp_of(msg), msg.range))

        def on_truth_odom(msg: Any) -> None:
            pose = msg.pose.pose
            rows['trajectory'].append(
                (stamp_of(msg), pose.position.x, pose.position.y, yaw_of(pose.orientation))
            )

        def on_odom(msg: Any) -> None:
            twist = msg.twist.twist
            speed = math.hypot(twist.linear.x, twist.linear.y)
            yaw = yaw_of(msg.pose.pose.orientation)
            rows['odometry'].append((stamp_of(msg), speed, yaw, twist.angular.z))

        def on_near(msg: Any) -> None:
            rows['near'].append((stamp_of(msg), msg.trigger_distance))

        def on_estimates(msg: Any) -> None:
            log.learner = msg.learner
            for estimate in msg.estimates:
                estimates.setdefault(estimate.region, []).append(
                    (stamp_of(msg), estimate.distance, estimate.distance_filtered)
                )

        def on_dictionary(msg: Any) -> None:
            log.dictionary = {
                'id': msg.dictionary_id,
                'source': msg.source,
                'method': msg.method,
                'num_textons': int(msg.num_textons),
                'stamp': stamp_of(msg),
            }

        def on_status(msg: Any) -> None:
            rows['status'].append(
                (stamp_of(msg), msg.training_samples, msg.near_collisions, msg.correlation)
            )

        def on_diagnostics(msg: Any) -> None:
            # The simulator's cumulative count of wall contacts (diagnostics 'collisions').
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                if 'room_width' in values and 'room_depth' in values:
                    try:
                        log.room = (float(values['room_width']), float(values['room_depth']))
                    except ValueError:
                        pass
                if 'estimate_age_ms_mean' in values and 'estimate_age_ms_max' in values:
                    try:
                        age = (
                            float(values['estimate_age_ms_mean']),
                            float(values['estimate_age_ms_max']),
                        )
                    except ValueError:
                        age = (math.nan, math.nan)
                    if all(math.isfinite(value) for value in age):
                        log.estimate_age_ms = age
                if 'lockstep_timeouts' in values:
                    try:
                        log.lockstep = {
                            key: float(values[key]) for key in LOCKSTEP_KEYS if key in values
                        }
                    except ValueError:
                        log.warnings.append("the diagnostics' lockstep figures are unreadable")
                if 'obstacles' in values and not log.obstacles:
                    try:
                        log.obstacles = parse_described(values['obstacles'])
                    except ObstacleError as exc:
                        log.warnings.append(f"the diagnostics' obstacles are unreadable: {exc}")
                for key, row in (
                    ('collisions', 'contacts'),
                    ('obstacle_contacts', 'obstacle_contacts'),
                ):
                    if key in values and 'sim_time' in values:
                        try:
                            rows[row].append((float(values['sim_time']), float(values[key])))
                        except ValueError:
                            continue

        names = self.topics
        handlers = [
            ('diagnostics', on_diagnostics),
            (names.truth.strip('/'), on_truth),
            ('ground_truth/odom', on_truth_odom),
            (names.range.strip('/'), on_proximity),
            (names.odom.strip('/'), on_odom),
            ('near_collision', on_near),
            ('distance/estimates', on_estimates),
            ('learner/status', on_status),
            ('textons/dictionary', on_dictionary),
        ]
        wanted = {}
        for topic, kind in self.reader.topics.items():
            if kind == IMAGE_TYPE or topic in self.foreign:
                continue
            for suffix, handler in handlers:
                if topic_suffix(topic, suffix):
                    wanted[topic] = handler
                    break
        image = self._image_topic
        log.image_count = sum(
            count
            for topic, count in self.reader.counts.items()
            if self.reader.topics.get(topic) == IMAGE_TYPE
            and (image is None or topic_suffix(topic, image.strip('/')))
        )
        for message in self.reader.messages(list(wanted)):
            wanted[message.topic](self._decode(message.data, message.typename))

        def sorted_array(values: list[tuple[float, ...]], width: int) -> np.ndarray:
            array = np.array(values, dtype=np.float64).reshape(-1, width)
            return array[np.argsort(array[:, 0], kind='stable')] if len(array) else array

        log.proximity = sorted_array(rows['proximity'], 4)
        log.ground_truth = sorted_array(rows['truth'], 2)
        log.trajectory = sorted_array(rows['trajectory'], 4)
        log.odometry = sorted_array(rows['odometry'], 4)
        log.speeds = log.odometry[:, :2]
        log.near_collisions = sorted_array(rows['near'], 2)
        log.status = sorted_array(rows['status'], 4)
        log.wall_contacts = sorted_array(rows['contacts'], 2)
        log.obstacle_contacts = sorted_array(rows['obstacle_contacts'], 2)
        log.heading_changes = heading_changes(log.odometry, self.headings)
        log.estimates = {region: sorted_array(v, 3) for region, v in estimates.items()}
        return log


def truth_at(log: FlightLog, stamps: np.ndarray, tolerance: float = 0.15) -> np.ndarray:
    """Ground-truth range nearest in time to each stamp (NaN when none within tolerance)."""
    truth = log.ground_truth
    result = np.full(len(stamps), np.nan)
    if not len(truth) or not len(stamps):
        return result
    index = np.clip(np.searchsorted(truth[:, 0], stamps), 1, len(truth) - 1)
    earlier = np.abs(stamps - truth[index - 1, 0])
    later = np.abs(truth[index, 0] - stamps)
    nearest = np.where(earlier <= later, index - 1, index)
    close = np.abs(truth[nearest, 0] - stamps) <= tolerance
    result[close] = truth[nearest[close], 1]
    # REP-117: +inf ground truth carries no number to correlate with.
    result[~np.isfinite(result)] = np.nan
    return result
