"""A region's distance estimate: what the learner produces and the avoidance controller reads.

One class for both (it was two, with different fields), with the fields of
delfly_ssl_msgs/DistanceEstimate; keyword-only, so a call cannot put a region name where a
distance goes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class RegionEstimate:
    """One region's estimate in metres (NaN: unknown, e.g. an untrained learner). The
    controller gets them keyed by region, so `region` may stay empty there."""

    region: str = ''
    distance: float = math.nan
    distance_filtered: float = math.nan
    spread: float = math.nan
