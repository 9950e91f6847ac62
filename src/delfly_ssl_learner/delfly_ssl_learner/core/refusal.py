"""Why the learning pipeline refused an input: one reason per refused call, returned.

Callers (the learner node, the offline tools) learn the reason from the call itself, never
by comparing counters before and after it. A reason whose value names a field of
online.InputCounters is counted there too.
"""

from __future__ import annotations

from enum import StrEnum


class Refusal(StrEnum):
    """The reason an event was not used (its value is the counter/rejection name)."""

    NO_DICTIONARY = 'no_dictionary'  # a frame before an expected dictionary is known
    WRONG_DICTIONARY = 'wrong_dictionary'  # a frame of another dictionary
    WRONG_LENGTH = 'wrong_length'  # a bin count that differs from the model's
    NOT_FINITE = 'not_finite'  # NaN or infinite bins, or a non-finite stamp
    NOT_NORMALISED = 'not_normalised'  # negative bins, or bins that do not sum to 1
    MISSING_REGION = 'missing_region'  # a region of the model is not in the frame
    NOT_DESCRIBED = 'not_described'  # an image before the in-flight dictionary is frozen
    BAD_NEAR_COLLISION = 'bad_near_collision'  # a non-finite stamp or trigger distance
    # A near collision that is no approach's end (core.proximity.TriggerCheck): the range
    # readings before it did not fall towards it (a spike, a reflection).
    NO_APPROACH = 'no_approach'
    # A near collision while the trained learner saw, confidently, a far obstacle.
    SEEN_FAR = 'seen_far'
    BAD_RANGE = 'bad_range'  # a NaN or negative proximity reading (REP-117)
    BAD_GROUND_TRUTH = 'bad_ground_truth'  # a NaN, infinite or negative true range
    BAD_SPEED = 'bad_speed'  # a non-finite or negative odometry speed
    BAD_ODOMETRY = 'bad_odometry'  # neither a finite speed nor a finite yaw

    @property
    def is_frame(self) -> bool:
        """True for the reasons a histogram or image frame is refused."""
        return self in _FRAME_REASONS


_FRAME_REASONS = frozenset(
    {
        Refusal.NO_DICTIONARY,
        Refusal.WRONG_DICTIONARY,
        Refusal.WRONG_LENGTH,
        Refusal.NOT_FINITE,
        Refusal.NOT_NORMALISED,
        Refusal.MISSING_REGION,
        Refusal.NOT_DESCRIBED,
    }
)
