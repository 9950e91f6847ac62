"""Parameter tables: every parameter of a node declared once, typed, described, validated.

- `ParamSpec`: one parameter, its typed default (the default's type is the parameter's type),
  why it exists, an optional validator and whether it is read at start only.
- `config_specs()`: ParamSpecs taken from a core config dataclass (default, type, description
  and validator from each field and its metadata), so a node and its core cannot drift apart.
- `ParameterTable`: declares a node's specs and checks updates (each value, then all values
  together, e.g. by building the core's config) and applies them after rclpy stored them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .errors import ConfigError
from .fields import DESCRIPTION, READ_ONLY, VALIDATE

Validator = Callable[[Any], 'str | None']  # returns an error text, or None when valid


class ParameterValidationError(ConfigError, ValueError):
    """A parameter value (at start or in an update) is refused."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, typed default (its type is the parameter's type), why it exists."""

    name: str
    default: Any
    description: str
    validate: Validator | None = None
    read_only: bool = False
    constraints: str = ''  # what `validate` accepts, in words, when it is no named validator


# -- validators (each returns an error text or None) --------------------------------------------


def finite(value: Any) -> str | None:
    """A finite number."""
    return None if _finite(value) else f'must be a finite number, got {value}'


def positive(value: Any) -> str | None:
    """Finite and > 0."""
    return None if _finite(value) and value > 0 else f'must be a finite number > 0, got {value}'


def non_negative(value: Any) -> str | None:
    """Finite and >= 0."""
    return None if _finite(value) and value >= 0 else f'must be a finite number >= 0, got {value}'


def at_least(low: float) -> Validator:
    """Finite and >= low."""

    def check(value: Any) -> str | None:
        return None if _finite(value) and value >= low else f'must be >= {low}, got {value}'

    CONSTRAINTS[check] = f'a finite number >= {low}'
    return check


def between(low: float, high: float) -> Validator:
    """Finite and within [low, high]."""

    def check(value: Any) -> str | None:
        if _finite(value) and low <= value <= high:
            return None
        return f'must lie within [{low}, {high}], got {value}'

    CONSTRAINTS[check] = f'a finite number within [{low}, {high}]'
    return check


def one_of(*allowed: str) -> Validator:
    """One of the given strings."""

    def check(value: Any) -> str | None:
        return None if value in allowed else f'must be one of {", ".join(allowed)}, got {value!r}'

    CONSTRAINTS[check] = f'one of {", ".join(allowed)}'
    return check


def non_empty(value: Any) -> str | None:
    """A non-empty string."""
    return None if isinstance(value, str) and value else 'must not be empty'


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


# What each validator above accepts, in words: the `additional_constraints` of the parameter's
# descriptor, which `param describe` shows (a validator of a node's own: no text).
CONSTRAINTS: dict[Validator, str] = {
    finite: 'a finite number',
    positive: 'a finite number > 0',
    non_negative: 'a finite number >= 0',
    non_empty: 'not empty',
}


def constraint_text(validate: Validator | None) -> str:
    """What `validate` accepts, in words ('' when unknown)."""
    return '' if validate is None else CONSTRAINTS.get(validate, '')


# -- specs from a core config dataclass -----------------------------------------------------------

_PARAMETER_TYPES = {'bool': bool, 'int': int, 'float': float, 'str': str}


def config_specs(
    config_type: type,
    names: Iterable[str] | None = None,
    *,
    read_only: bool = False,
) -> tuple[ParamSpec, ...]:
    """ParamSpecs for fields of the dataclass `config_type` (all, or `names` in that order).

    Each field gives the parameter's default and type (an int default of a `float` field is
    declared as a double, so `4` in the dataclass is still a double parameter), and its
    metadata the `description` (required: every parameter says why it exists), an optional
    `validate` and `read_only`. A name that is no field, a field without a description, or a
    field whose type is no ROS parameter type is a TypeError: a programming error at import.
    """
    by_name = {f.name: f for f in dataclasses.fields(config_type)}
    wanted = list(by_name) if names is None else list(names)
    specs = []
    for name in wanted:
        field = by_name.get(name)
        if field is None:
            raise TypeError(f'{config_type.__name__} has no field {name!r}')
        kind = _PARAMETER_TYPES.get(field.type if isinstance(field.type, str) else '')
        if kind is None and isinstance(field.type, type):
            kind = field.type if field.type in _PARAMETER_TYPES.values() else None
        if kind is None:
            raise TypeError(f'{config_type.__name__}.{name}: {field.type} is no parameter type')
        description = field.metadata.get(DESCRIPTION)
        if not description:
            raise TypeError(f'{config_type.__name__}.{name} has no description in its metadata')
        if field.default is not dataclasses.MISSING:
            default = field.default
        elif field.default_factory is not dataclasses.MISSING:
            default = field.default_factory()
        else:
            raise TypeError(f'{config_type.__name__}.{name} has no default')
        if kind is float and isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        specs.append(
            ParamSpec(
                name,
                default,
                description,
                field.metadata.get(VALIDATE),
                read_only or bool(field.metadata.get(READ_ONLY, False)),
            )
        )
    return tuple(specs)


_TYPE_WORDS = {bool: 'a boolean', int: 'an integer', float: 'a double', str: 'a string'}


def type_hint(spec: ParamSpec, value: Any, fallback: str) -> str:
    """One line for a start value of the wrong type, with how to write it: `-p NAME:=VALUE`
    reads the value as YAML, so digits are an integer even for a string parameter."""
    want = type(spec.default)
    if want not in _TYPE_WORDS or value is None or isinstance(value, (list, tuple)):
        return fallback
    what = _TYPE_WORDS.get(type(value), type(value).__name__)
    text = ('true' if value else 'false') if isinstance(value, bool) else str(value)
    name = spec.name
    if want is str:
        how = (
            f"quote it: -p \"{name}:='{text}'\" on the command line, {name}: '{text}' in a "
            'params file'
        )
    elif want is float and isinstance(value, int) and not isinstance(value, bool):
        how = f'write it with a decimal point: -p {name}:={text}.0'
    else:
        how = f'give {_TYPE_WORDS[want]}'
    return f'{name} is {_TYPE_WORDS[want]}, but {text!r} was read as {what}; {how}'


def defaults(specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """{name: default} of a table (what its YAML config file lists)."""
    return {spec.name: spec.default for spec in specs}


# -- parameter table ------------------------------------------------------------------------------


class ParameterTable:
    """Declares a node's parameters from specs and validates/applies updates to them.

    `check(values)` validates the whole candidate set (cross-parameter rules, e.g. by building
    the core's config) and returns an error text or None; `apply(values)` runs after rclpy has
    stored accepted values, with the full current set. `start_only` names parameters that
    are read once at start: an update of one is refused (with the reason 'read at start
    only'), where `read_only` specs are refused by rclpy itself.
    """

    def __init__(
        self,
        node: Node,
        specs: Iterable[ParamSpec],
        check: Callable[[dict[str, Any]], str | None] | None = None,
        apply: Callable[[dict[str, Any]], None] | None = None,
        start_only: Iterable[str] = (),
    ) -> None:
        self._node = node
        self._specs = {spec.name: spec for spec in specs}
        self._check = check
        self._apply = apply
        self._start_only = frozenset(start_only)
        for spec in self._specs.values():
            try:
                node.declare_parameter(
                    spec.name,
                    spec.default,
                    ParameterDescriptor(
                        description=spec.description,
                        read_only=spec.read_only,
                        additional_constraints=spec.constraints or constraint_text(spec.validate),
                    ),
                )
            except InvalidParameterTypeException as exc:
                given = getattr(node, '_parameter_overrides', {}).get(spec.name)
                value = given.value if given is not None else None
                raise ParameterValidationError(type_hint(spec, value, str(exc))) from exc
        error = self.validate(self.values())
        if error:
            raise ParameterValidationError(error)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)

    def values(self) -> dict[str, Any]:
        """Current values of the table's parameters."""
        return {name: self._node.get_parameter(name).value for name in self._specs}

    def __getitem__(self, name: str) -> Any:
        return self._node.get_parameter(name).value

    def validate(self, values: Mapping[str, Any]) -> str | None:
        """Error text for the first bad value (per parameter, then together), else None."""
        for name, value in values.items():
            spec = self._specs.get(name)
            if spec is not None and spec.validate is not None:
                error = spec.validate(value)
                if error:
                    return f'{name} {error}'
        if self._check is not None:
            return self._check(dict(values))
        return None

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name in self._start_only:
                reason = f'{param.name} is read at start only'
                return SetParametersResult(successful=False, reason=reason)
        candidate = self.values()
        for param in params:
            if param.name in self._specs:
                candidate[param.name] = param.value
        error = self.validate(candidate)
        if error:
            self._node.get_logger().warning(f'parameter update refused: {error}')
            return SetParametersResult(successful=False, reason=error)
        return SetParametersResult(successful=True)

    def _on_post_set(self, params: list[Parameter]) -> None:
        if self._apply is not None and any(p.name in self._specs for p in params):
            self._apply(self.values())
