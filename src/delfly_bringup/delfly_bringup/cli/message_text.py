"""ROS messages as YAML-like text for `delfly topic echo`, with long arrays shortened.

Works on any generated rclpy message class (through get_fields_and_field_types) without
rosidl_runtime_py, which is not installed here. Kept free of rclpy imports so it is tested
on plain objects too.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any


def is_message(value: object) -> bool:
    """True for generated message instances (they describe their fields)."""
    return hasattr(type(value), 'get_fields_and_field_types')


def _is_array(value: object) -> bool:
    if isinstance(value, (str, bytes, bytearray)):
        return isinstance(value, (bytes, bytearray))
    return isinstance(value, Sequence) or (hasattr(value, 'tolist') and hasattr(value, 'shape'))


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        if math.isnan(value):
            return '.nan'
        if math.isinf(value):
            return '.inf' if value > 0 else '-.inf'
        return repr(value)
    if isinstance(value, str):
        plain = value and value.strip() == value and not any(c in value for c in ':#\'"\n[]{},')
        return value if plain else "'" + value.replace("'", "''").replace('\n', '\\n') + "'"
    if hasattr(value, 'item'):  # numpy scalar
        return _scalar(value.item())
    return str(value)


def _element_type(type_name: str) -> str:
    """'sequence<uint8>', 'sequence<uint8, 5>', 'double[36]' -> 'uint8', 'uint8', 'double'."""
    match = re.fullmatch(r'sequence<([^,>]+)(?:, ?\d+)?>|([^\[]+)\[\d*\]', type_name)
    if match is None:
        return type_name
    return match.group(1) or match.group(2)


def _field_lines(
    name: str, value: Any, type_name: str, indent: str, no_arr: bool, max_items: int
) -> list[str]:
    if is_message(value):
        return [f'{indent}{name}:', *message_lines(value, indent + '  ', no_arr, max_items)]
    if not _is_array(value):
        return [f'{indent}{name}: {_scalar(value)}']
    items = list(value.tolist() if hasattr(value, 'tolist') else value)
    if no_arr:
        element = _element_type(type_name)
        return [f"{indent}{name}: '<sequence type: {element}, length: {len(items)}>'"]
    if items and is_message(items[0]):
        lines = [f'{indent}{name}:']
        for item in items[:max_items]:
            inner = message_lines(item, indent + '  ', no_arr, max_items)
            if inner:
                inner[0] = f'{indent}- {inner[0][len(indent) + 2 :]}'
            lines += inner or [f'{indent}- {{}}']
        if len(items) > max_items:
            lines.append(f"{indent}- '... ({len(items) - max_items} more, {len(items)} in all)'")
        return lines
    shown = ', '.join(_scalar(v) for v in items[:max_items])
    if len(items) > max_items:
        shown += f", '...'] # {len(items)} items"
        return [f'{indent}{name}: [{shown}']
    return [f'{indent}{name}: [{shown}]']


def message_lines(
    message: Any, indent: str = '', no_arr: bool = False, max_items: int = 16
) -> list[str]:
    """The lines of one message, nested messages indented by two spaces."""
    lines: list[str] = []
    for name, type_name in message.get_fields_and_field_types().items():
        value = getattr(message, name)
        lines += _field_lines(name, value, type_name, indent, no_arr, max_items)
    return lines


def format_message(message: Any, no_arr: bool = False, max_items: int = 16) -> str:
    """One message as YAML-like text (no trailing separator)."""
    return '\n'.join(message_lines(message, '', no_arr, max_items))


def _csv_value(value: Any, type_name: str, truncate_length: int | None, no_arr: bool) -> str:
    if is_message(value):
        return message_csv(value, truncate_length=truncate_length, no_arr=no_arr)
    if _is_array(value) and not isinstance(value, (bytes, bytearray)):
        items = list(value.tolist() if hasattr(value, 'tolist') else value)
        if no_arr:
            return f'<sequence type: {_element_type(type_name)}, length: {len(items)}>'
        parts = []
        for index, item in enumerate(items):
            if truncate_length is not None and index >= truncate_length:
                parts.append('...')
                break
            parts.append(_csv_value(item, _element_type(type_name), truncate_length, no_arr))
        return ','.join(parts)
    if isinstance(value, str) and truncate_length is not None and len(value) > truncate_length:
        value = value[:truncate_length] + '...'
    if isinstance(value, bytes) and truncate_length is not None and len(value) > truncate_length:
        value = value[:truncate_length] + b'...'
    if hasattr(value, 'item') and not isinstance(value, (str, bytes)):
        value = value.item()
    return str(value)


def message_csv(message: Any, truncate_length: int | None = 128, no_arr: bool = False) -> str:
    """One message as one line of comma-separated values, every field recursively in
    field order (ros2 topic echo --csv, as rosidl_runtime_py's message_to_csv)."""
    return ','.join(
        _csv_value(getattr(message, name), type_name, truncate_length, no_arr)
        for name, type_name in message.get_fields_and_field_types().items()
    )
