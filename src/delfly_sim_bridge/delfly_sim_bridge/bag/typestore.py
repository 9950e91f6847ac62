"""A rosbags typestore for ROS 2 Jazzy plus the project's delfly_ssl_msgs types."""

from __future__ import annotations

import os
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from delfly_sim_bridge.errors import SimBridgeError

CUSTOM_PACKAGE = 'delfly_ssl_msgs'


class TypestoreError(SimBridgeError, RuntimeError):
    """The custom message definitions cannot be found or parsed."""


def find_msg_dirs() -> list[Path]:
    """Where delfly_ssl_msgs/msg lives: the source tree, then every ament prefix."""
    candidates = [Path(__file__).resolve().parents[3] / CUSTOM_PACKAGE / 'msg']
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / CUSTOM_PACKAGE / 'msg')
    return [c for c in candidates if c.is_dir()]


def make_typestore(msg_dirs: list[Path] | None = None) -> Typestore:
    """Jazzy typestore with delfly_ssl_msgs registered (from the first msg dir found)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    dirs = find_msg_dirs() if msg_dirs is None else [Path(d) for d in msg_dirs]
    if not dirs:
        return store
    types = {}
    for path in sorted(dirs[0].glob('*.msg')):
        try:
            types.update(get_types_from_msg(path.read_text(), f'{CUSTOM_PACKAGE}/msg/{path.stem}'))
        except (OSError, ValueError) as exc:
            raise TypestoreError(f'cannot parse {path}: {exc}') from exc
    store.register(types)
    return store
