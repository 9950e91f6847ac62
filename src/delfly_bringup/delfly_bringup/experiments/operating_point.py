"""The measured operating point of the simulated room, in one place.

The core, the nodes and their config files default to the paper's values (R = 24 textons,
N = 10 × 7 = 70 patches per region, a 1.2 m front threshold), as the method and the issues
specify. In the default simulated room, measurement over five seeds (docs/results.md) found
values that reach the product's targets: 48 textons (with 24, the low-contrast brick wall
falls into one texton at every distance), 20 × 14 patches, and avoidance thresholds of
1.5 m / 1.8 m (with 1.2 m the estimate crosses the threshold too late to turn away). The main
job (tools/fly) and the in-process loop fly with these unless told `--paper-defaults`.

The 48 textons are learned in flight, from the room's first seconds, like every flight's
dictionary (the histogram node's default `dictionary_mode: in_flight`): no manual step. The
figures in docs/results.md were measured with the hand-made `textons_sim_r48.json` (still
shipped and selectable as a dictionary file); they are to be measured again in-flight.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from delfly_ssl_learner.core.avoidance import AvoidanceConfig
from delfly_ssl_learner.core.histogram import DENSE_GRID

SIM_ROOM_DICTIONARY = 'textons_sim_r48.json'  # the hand-made file the first figures used
SIM_ROOM_TEXTONS = 48  # R of the operating point (the core's and the node's default: 24)
# The controller of the operating point: the core's config with the measured thresholds.
SIM_ROOM_AVOIDANCE = dataclasses.replace(
    AvoidanceConfig(), front_threshold=1.5, left_threshold=1.8
)


def sim_room_dictionary() -> str:
    """Path of the hand-made 48-texton dictionary of the default simulated room."""
    from delfly_ssl_learner.histogram_node import default_dictionary_path

    return os.path.join(os.path.dirname(default_dictionary_path()), SIM_ROOM_DICTIONARY)


def changed_fields(config: Any, baseline: Any) -> dict[str, Any]:
    """The fields of a core config that differ from the baseline's (the node parameters of
    the same names: the node tables take those names from the same dataclasses)."""
    return {
        f.name: getattr(config, f.name)
        for f in dataclasses.fields(config)
        if getattr(config, f.name) != getattr(baseline, f.name)
    }


def sim_room_parameters() -> dict[str, dict[str, Any]]:
    """Node parameters of the operating point, by graph process name.

    Only what differs from the nodes' defaults, taken from the core: a name or type that is
    not the node table's fails test/test_config_files.py, not a flight.
    """
    return {
        'histogram': {
            'grid_columns': DENSE_GRID[0],
            'grid_rows': DENSE_GRID[1],
            'dictionary_mode': 'in_flight',
            'in_flight_textons': SIM_ROOM_TEXTONS,
        },
        'avoidance': changed_fields(SIM_ROOM_AVOIDANCE, AvoidanceConfig()),
    }
