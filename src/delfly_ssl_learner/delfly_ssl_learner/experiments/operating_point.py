"""The measured operating point of the simulated room, in one place.

The core, the nodes and their config files default to the paper's values (R = 24 textons,
N = 10 × 7 = 70 patches per region, a 1.2 m front threshold), as the method and the issues
specify. In the default simulated room, measurement over five seeds (docs/results.md) found
values that reach the product's targets: 48 textons (with 24, the low-contrast brick wall
falls into one texton at every distance), 20 × 14 patches, and avoidance thresholds of
1.5 m / 1.8 m (with 1.2 m the estimate crosses the threshold too late to turn away). The main
job (tools/fly) and the in-process loop fly with these unless told `--paper-defaults`.
"""

from __future__ import annotations

import os
from typing import Any

SIM_ROOM_DICTIONARY = 'textons_sim_r48.json'


def sim_room_dictionary() -> str:
    """Path of the 48-texton dictionary learned in the default simulated room."""
    from ..histogram_node import default_dictionary_path

    return os.path.join(os.path.dirname(default_dictionary_path()), SIM_ROOM_DICTIONARY)


def sim_room_parameters() -> dict[str, dict[str, Any]]:
    """Node parameters of the operating point, by graph process name."""
    return {
        'histogram': {
            'grid_columns': 20,
            'grid_rows': 14,
            'dictionary_file': sim_room_dictionary(),
        },
        'avoidance': {'front_threshold': 1.5, 'left_threshold': 1.8},
    }
