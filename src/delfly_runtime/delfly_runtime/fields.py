"""Config dataclass fields that say what they are, so a node's parameter table can be made
from a core's config (params.config_specs) instead of copying it.

`described(default, 'why, unit')` is a dataclass field whose metadata carries the parameter's
description (and whether it is read at start only); the field's type and default are the
parameter's. Plain data, no rclpy: the ROS-free cores of every package (the learner's, the
simulator's) import it.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any

# Keys of a config field's `metadata` that params.config_specs() reads: `described` writes
# the first two; a validator is for configs that do not validate themselves.
DESCRIPTION = 'description'
READ_ONLY = 'read_only'
VALIDATE = 'validate'


def described(default: Any, description: str, *, read_only: bool = False) -> Any:
    """A dataclass field with this default and a description (and read-only flag) attached."""
    return field(default=default, metadata={DESCRIPTION: description, READ_ONLY: read_only})
