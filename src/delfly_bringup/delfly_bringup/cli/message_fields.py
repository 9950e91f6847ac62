"""Fill a generated ROS message (or service request) from YAML text, as `ros2 topic pub` and
`ros2 service call` take it: `'{data: hello}'`, `'{linear: {x: 0.2}}'`, `'x: 1'`.

rosidl_runtime_py (which ros2cli uses for this) is not installed, so this walks the
message's own field table (get_fields_and_field_types). Kept free of rclpy imports.
"""

from __future__ import annotations

import importlib
import re
from typing import Any

import yaml

from delfly_bringup.errors import BringupError
from delfly_bringup.msg_types import FLOAT_TYPES, INTEGER_TYPES

_SEQUENCE = re.compile(r'^sequence<([^,>]+)(?:, ?\d+)?>$|^([^\[]+)\[\d*\]$')
# The names rosidl's field tables use besides the .msg ones (IDL: double, octet).
_FLOATS = FLOAT_TYPES | {'float', 'double'}
_INTEGERS = INTEGER_TYPES | {'octet', 'char', 'byte'}


class MessageFieldError(BringupError, ValueError):
    """The YAML does not fit the message (unknown field, wrong type, not a mapping)."""


def parse_values(text: str | None) -> dict[str, Any]:
    """The YAML mapping of the values (empty or missing text: no values)."""
    if text is None or not text.strip():
        return {}
    try:
        values = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0]
        raise MessageFieldError(f'the values are not valid YAML: {first}') from exc
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise MessageFieldError(f'the values must be a YAML mapping, got {text!r}')
    return values


def _nested_class(type_name: str) -> type | None:
    """'geometry_msgs/Point' or 'geometry_msgs/msg/Point' -> its class; None for primitives."""
    if '/' not in type_name:
        return None
    parts = type_name.split('/')
    package, name = parts[0], parts[-1]
    kind = parts[1] if len(parts) == 3 else 'msg'
    try:
        cls: type = getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError) as exc:
        raise MessageFieldError(f'cannot import {type_name}: {exc}') from exc
    return cls


def _element(type_name: str) -> tuple[str, bool]:
    """(element type, is array) of a field type such as 'sequence<double>' or 'double[3]'."""
    match = _SEQUENCE.match(type_name)
    if match is None:
        return type_name, False
    return (match.group(1) or match.group(2)), True


def _scalar(value: Any, element: str, where: str) -> Any:
    base = re.sub(r'<=?\d+$', '', element)  # bounded strings: string<=10
    if base in _FLOATS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MessageFieldError(f'{where}: expected a number, got {value!r}')
        return float(value)
    if base in _INTEGERS:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageFieldError(f'{where}: expected an integer, got {value!r}')
        return bytes([value]) if base == 'octet' else value
    if base == 'boolean':
        if not isinstance(value, bool):
            raise MessageFieldError(f'{where}: expected true or false, got {value!r}')
        return value
    if base in ('string', 'wstring'):
        if not isinstance(value, str):  # ros2 refuses 12 or [1] for a string too
            raise MessageFieldError(f"{where}: expected a string, got {value!r} (quote it: '12')")
        return value
    raise MessageFieldError(f'{where}: unsupported field type {element}')


def set_message_fields(message: Any, values: dict[str, Any], where: str = '') -> Any:
    """Assign `values` to the fields of `message` (recursively); returns the message."""
    fields = message.get_fields_and_field_types()
    for name, value in values.items():
        at = f'{where}.{name}' if where else str(name)
        if name not in fields:
            known = ', '.join(fields) or 'none'
            raise MessageFieldError(f'{at}: no such field (fields: {known})')
        element, is_array = _element(fields[name])
        nested = _nested_class(element)
        if is_array:
            if not isinstance(value, list):
                raise MessageFieldError(f'{at}: expected a list, got {value!r}')
            if nested is not None and any(not isinstance(v, dict) for v in value):
                raise MessageFieldError(f'{at}: expected a list of mappings')
            value = [
                set_message_fields(nested(), item, f'{at}[{i}]')
                if nested is not None
                else _scalar(item, element, f'{at}[{i}]')
                for i, item in enumerate(value)
            ]
        elif nested is not None:
            if not isinstance(value, dict):
                raise MessageFieldError(f'{at}: expected a mapping, got {value!r}')
            value = set_message_fields(getattr(message, name), value, at)
        else:
            value = _scalar(value, element, at)
        try:
            setattr(message, name, value)
        except (AssertionError, TypeError, ValueError) as exc:
            raise MessageFieldError(f'{at}: {exc or "value refused by the message"}') from exc
    return message


def check_field_path(message_class: type, path: list[str]) -> None:
    """MessageFieldError unless `path` (echo --field pose.pose.position, split at the dots)
    names a field of the message type: each part a field of the one before, every part but
    the last a nested message (not an array of them)."""
    cls: type | None = message_class
    for index, part in enumerate(path):
        where = '.'.join(path[: index + 1])
        if cls is None:
            raise MessageFieldError(f'{".".join(path[:index])} is no message, it has no {part!r}')
        fields = cls.get_fields_and_field_types()  # type: ignore[attr-defined]
        if part not in fields:
            known = ', '.join(fields) or 'none'
            raise MessageFieldError(f'{where}: no such field (fields: {known})')
        element, is_array = _element(fields[part])
        if is_array and index < len(path) - 1:
            raise MessageFieldError(f'{where} is an array: it has no fields')
        cls = _nested_class(element)
