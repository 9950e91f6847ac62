"""The paper's settings as a preset, in one place (`--paper-defaults`).

The nodes' defaults are what measured best across rooms, clean and under the troubles of a
real camera and range sensor (docs/defaults.md): 48 textons learned in flight from patches
normalised as core.textons.DEFAULT_NORMALISATION says, 20 × 14 patches per region, avoidance
thresholds of 1.5 m / 1.8 m, and near collisions that teach only when they end an approach.
The paper's (and the camera board's) values stay available: R = 24 raw RGB textons, 10 × 7
patches, the 1.2 m front threshold, every trigger learned from. `tools/fly --paper-defaults`,
`delfly fly-in-process --paper-defaults`, `delfly rooms --paper-defaults` and
`delfly evaluate --paper-defaults` fly or replay with these; the config files carry them as
a commented block.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from delfly_ssl_learner.core.avoidance import PAPER_THRESHOLDS, AvoidanceConfig
from delfly_ssl_learner.core.histogram import ON_BOARD_GRID
from delfly_ssl_learner.core.online import OnlineConfig
from delfly_ssl_learner.core.textons import PAPER_NUM_TEXTONS

# The hand-made 48-texton dictionary of the default room the first operating-point figures
# were measured with (raw patches); still shipped and selectable as a dictionary file.
SIM_ROOM_DICTIONARY = 'textons_sim_r48.json'
PAPER_DICTIONARY = 'textons_paper_r24.json'  # the camera board's: R = 24, raw patches
PAPER_HISTOGRAM: dict[str, Any] = {
    'grid_columns': ON_BOARD_GRID[0],
    'grid_rows': ON_BOARD_GRID[1],
    'in_flight_textons': PAPER_NUM_TEXTONS,
    'normalisation': 'none',
}
PAPER_AVOIDANCE = dataclasses.replace(
    AvoidanceConfig(),
    front_threshold=PAPER_THRESHOLDS[0],
    left_threshold=PAPER_THRESHOLDS[1],
    evasive_direction='random',  # the paper's simulation: a random side at every wall
    vision_turn_extra_deg=0.0,  # the paper's vision turn ends with its threshold
    vision_turn_speed_factor=1.0,  # and flies it at the straight flight speed
    evasive_speed=0.2,  # the paper gives none; the preset's figures were flown at 0.2 m/s
)
# The paper learns from every trigger (learner node parameter names).
PAPER_LEARNER: dict[str, Any] = {'trigger_approach_readings': 0, 'trigger_doubt_distance': 0.0}
# The same as OnlineConfig fields (the offline paths).
PAPER_ONLINE: dict[str, Any] = {'trigger_approach_readings': 0, 'trigger_doubt_distance': 0.0}


def shipped_dictionary(name: str) -> str:
    """Path of a dictionary file shipped in the learner package's config folder."""
    from delfly_ssl_learner.histogram_node import default_dictionary_path

    return os.path.join(os.path.dirname(default_dictionary_path()), name)


def sim_room_dictionary() -> str:
    """Path of the hand-made 48-texton dictionary of the default simulated room."""
    return shipped_dictionary(SIM_ROOM_DICTIONARY)


def changed_fields(config: Any, baseline: Any) -> dict[str, Any]:
    """The fields of a core config that differ from the baseline's (the node parameters of
    the same names: the node tables take those names from the same dataclasses)."""
    return {
        f.name: getattr(config, f.name)
        for f in dataclasses.fields(config)
        if getattr(config, f.name) != getattr(baseline, f.name)
    }


def _differing(values: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    return {name: value for name, value in values.items() if defaults.get(name) != value}


def paper_parameters() -> dict[str, dict[str, Any]]:
    """Node parameters of the paper's settings, by graph process name: only what differs
    from the nodes' defaults (test/test_config_files.py checks names and types)."""
    from delfly_ssl_learner import histogram_node, learner_node

    histogram_defaults = {spec.name: spec.default for spec in histogram_node.PARAMS}
    learner_defaults = {spec.name: spec.default for spec in learner_node.PARAMS}
    parameters = {
        'histogram': _differing(PAPER_HISTOGRAM, histogram_defaults),
        'avoidance': changed_fields(PAPER_AVOIDANCE, AvoidanceConfig()),
        'learner': _differing(PAPER_LEARNER, learner_defaults),
    }
    return {process: values for process, values in parameters.items() if values}


def paper_online() -> dict[str, Any]:
    """OnlineConfig values of the paper's settings that differ from the core's defaults."""
    return _differing(PAPER_ONLINE, dataclasses.asdict(OnlineConfig()))
