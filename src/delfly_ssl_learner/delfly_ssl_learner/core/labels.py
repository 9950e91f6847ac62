"""Retrograde labelling: distances for the frames recorded just before a near collision.

Between heading changes the vehicle flies straight at a (nearly) constant speed, so a frame
recorded at time t, before the proximity sensor fired at t_trigger with distance
d_trigger, was d = d_trigger + v·(t_trigger − t) from the obstacle (paper §III-A.2).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import ConfigurationError, LearnerError

DEFAULT_BUFFER_SIZE = 64  # frames, as the on-board ring buffer
DEFAULT_SPEED = 0.55  # m/s, the DelFly's forward speed in the paper
DEFAULT_MAX_LABEL_DISTANCE = 5.0  # m


@dataclass(frozen=True)
class LabelledBatch:
    """Feature rows (one per frame) with their distance labels and frame stamps."""

    features: np.ndarray  # (M, F)
    labels: np.ndarray  # (M,) metres
    stamps: np.ndarray  # (M,) seconds

    def __len__(self) -> int:
        return int(self.labels.shape[0])


class RetrogradeLabeller:
    """Ring buffer of recent feature rows, labelled at a near collision and then emptied.

    Speed is either the constant given at the collision (v·Δt) or, when frames carry their
    own speed (odometry), the distance integrated backwards over those speeds.
    """

    def __init__(
        self,
        buffer_size: int = DEFAULT_BUFFER_SIZE,
        default_speed: float = DEFAULT_SPEED,
        max_label_distance: float = DEFAULT_MAX_LABEL_DISTANCE,
        use_frame_speeds: bool = True,
    ) -> None:
        if buffer_size < 1:
            raise ConfigurationError(f'buffer_size must be >= 1, got {buffer_size}')
        if not (math.isfinite(default_speed) and default_speed > 0):
            raise ConfigurationError(f'default_speed must be > 0, got {default_speed}')
        if not max_label_distance > 0:
            raise ConfigurationError(f'max_label_distance must be > 0, got {max_label_distance}')
        self.buffer_size = int(buffer_size)
        self.default_speed = float(default_speed)
        self.max_label_distance = float(max_label_distance)
        self.use_frame_speeds = use_frame_speeds
        self._frames: deque[tuple[float, np.ndarray, float]] = deque(maxlen=self.buffer_size)
        # Stamps of heading changes not yet applied: odometry that reports a turn may arrive
        # before the near collision that caused it, so frames are cut off by stamp.
        self._boundaries: deque[float] = deque(maxlen=8)

    def __len__(self) -> int:
        return len(self._frames)

    def add(self, stamp: float, features: np.ndarray, speed: float | None = None) -> None:
        """Remember one frame's features; a frame older than the newest restarts the buffer."""
        row = np.asarray(features, dtype=np.float64).reshape(-1)
        if self._frames and row.shape != self._frames[-1][1].shape:
            raise LearnerError(
                f'feature length {row.size} differs from buffered {self._frames[-1][1].size}'
            )
        if self._frames and stamp < self._frames[-1][0]:
            self.clear()
        frame_speed = float(speed) if speed is not None and math.isfinite(speed) else math.nan
        self._frames.append((float(stamp), row, frame_speed))

    def clear(self) -> None:
        """Forget buffered frames (heading change, time jump, reset)."""
        self._frames.clear()
        self._boundaries.clear()

    def heading_changed(self, stamp: float) -> None:
        """The heading changed at `stamp`: no later trigger labels frames from before it.

        Frames before it stay available to a trigger stamped before it, since messages from
        different sensors arrive in any order.
        """
        if not math.isfinite(stamp):
            self.clear()
            return
        self._boundaries.append(float(stamp))
        # Frames older than every boundary's predecessor can never be labelled again.
        if len(self._boundaries) > 1:
            oldest_useful = sorted(self._boundaries)[-2]
            while self._frames and self._frames[0][0] < oldest_useful:
                self._frames.popleft()

    def label(
        self, trigger_stamp: float, trigger_distance: float, speed: float | None = None
    ) -> LabelledBatch:
        """Label buffered frames up to the trigger and empty the buffer (the vehicle turns).

        Frames recorded after the trigger are not labelled. Labels above max_label_distance
        are dropped: retrograde extrapolation is least reliable far back.
        """
        if not (math.isfinite(trigger_distance) and trigger_distance >= 0):
            raise LearnerError(f'trigger_distance must be finite and >= 0, got {trigger_distance}')
        constant = self.default_speed if speed is None or not math.isfinite(speed) else speed
        if constant < 0:
            raise LearnerError(f'speed must be >= 0, got {constant}')
        start = max((b for b in self._boundaries if b <= trigger_stamp), default=-math.inf)
        frames = [frame for frame in self._frames if start <= frame[0] <= trigger_stamp]
        self._frames.clear()
        self._boundaries.clear()
        if not frames:
            return LabelledBatch(np.empty((0, 0)), np.empty(0), np.empty(0))
        stamps = np.array([frame[0] for frame in frames])
        features = np.stack([frame[1] for frame in frames])
        frame_speeds = np.array([frame[2] for frame in frames])
        if self.use_frame_speeds and np.all(np.isfinite(frame_speeds)):
            # Integrate speed backwards from the trigger: trapezoids between frames, and the
            # newest frame's speed from its stamp to the trigger.
            gaps = np.diff(np.append(stamps, trigger_stamp))
            mid_speeds = np.append((frame_speeds[:-1] + frame_speeds[1:]) / 2, frame_speeds[-1])
            travelled = np.cumsum((gaps * mid_speeds)[::-1])[::-1]
            labels = trigger_distance + travelled
        else:
            labels = trigger_distance + constant * (trigger_stamp - stamps)
        keep = labels <= self.max_label_distance
        return LabelledBatch(features[keep], labels[keep], stamps[keep])
