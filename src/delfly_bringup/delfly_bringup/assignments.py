"""`--set TARGET.NAME=VALUE`: the one parser of every command that takes it (`delfly launch`,
`tools/fly`, `delfly fly-in-process`, `delfly rooms`), and its checks against tables.

A target is a graph process (the launcher, tools/fly) or a group of settings (the in-process
tools: `online`, `avoidance`, a learner kind, ...). The value is read as YAML, as ros2 reads
`-p name:=value`, but kept as written too (`Written`): a string-typed name takes the text as
it was typed, so `--set learner.dictionary_id=1234567890123456` stays that string (issue 20:
YAML made it an integer and the learner could not start), and `0123` stays `0123`.

A table maps each name a target takes to its typed default; a name that is not in it is
refused with a did-you-mean (a typo must not be silently ignored: the issue
was `--set learner.filter_time_constnt=0.5`), and the value must have the default's type,
except that an integer is taken for a double (`--set learner.default_speed=1`). Every
problem of a command line is reported at once, before anything starts. No rclpy import.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import yaml

from delfly_bringup.errors import GraphError

# A table: every name a target takes -> its default (the default's type is the name's type;
# None: any value).
Table = Mapping[str, Any]


class AssignmentError(GraphError):
    """One or more `--set` assignments cannot be used (each problem is one line)."""

    def __init__(self, problems: list[str], source: str = 'command line') -> None:
        super().__init__(source, problems)
        lines = '\n'.join(f'  - {problem}' for problem in self.problems)
        self.args = (f'invalid --set ({len(self.problems)} problem(s)):\n{lines}',)


@dataclass(frozen=True)
class Written:
    """A scalar as written (`text`) and as YAML reads it (`value`, not a string): a
    string-typed parameter takes the text, any other the value (typed_value)."""

    text: str
    value: Any


def written(text: str, value: Any) -> Any:
    """`value` read from `text`, kept as Written when YAML made a number or a boolean of it."""
    if isinstance(value, (bool, int, float)):
        return Written(text, value)
    return value


def plain(value: Any) -> Any:
    """The YAML value of a Written, anything else as it is."""
    return value.value if isinstance(value, Written) else value


@dataclass(frozen=True)
class Assignment:
    """One `--set TARGET.NAME=VALUE`: as typed, and parsed."""

    text: str
    target: str
    name: str
    value: Any


def parse_assignment(text: str, form: str = 'target.name=value') -> Assignment:
    """`target.name=value` with the value read as YAML (a scalar or a list); `form` is how
    the command's help spells it, for the error."""
    target_name, sep, raw = text.partition('=')
    target, dot, name = target_name.partition('.')
    if not sep or not dot or not target or not name:
        raise AssignmentError([f'--set {text!r}: expected {form}'])
    try:
        value = yaml.safe_load(raw) if raw else ''
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0]
        raise AssignmentError([f'--set {text!r}: the value is not valid YAML ({first})']) from exc
    if value is None or isinstance(value, dict):
        raise AssignmentError([f'--set {text!r}: the value must be a scalar or a list'])
    return Assignment(text, target.strip(), name.strip(), written(raw.strip(), value))


def parse_all(
    texts: Iterable[str], form: str = 'target.name=value'
) -> tuple[list[Assignment], list[str]]:
    """The assignments that parse, and the problems of those that do not."""
    parsed, problems = [], []
    for text in texts:
        try:
            parsed.append(parse_assignment(text, form))
        except AssignmentError as exc:
            problems += exc.problems
    return parsed, problems


def parse_assignments(texts: Iterable[str], form: str = 'target.name=value') -> list[Assignment]:
    """Every assignment parsed; all problems in one AssignmentError."""
    parsed, problems = parse_all(texts, form)
    if problems:
        raise AssignmentError(problems)
    return parsed


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """'; did you mean 'x'?' for the closest known name, or ''."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f"; did you mean '{close[0]}'?" if close else ''


_TYPE_WORDS = {bool: 'a boolean', int: 'an integer', float: 'a double', str: 'a string'}


def _kind(value: Any) -> type | None:
    for kind in (bool, int, float, str):
        if isinstance(value, kind):
            return kind
    return None


def _scalar(value: Any, default: Any, ints_for_doubles: bool) -> Any:
    want = _kind(default)
    if isinstance(value, Written):
        if want is str:
            return value.text  # as typed: digits, 0123, true, 1e5 stay the text
        value = value.value
    have = _kind(value)
    if want is float and have is int and ints_for_doubles:
        return float(value)  # 1 for a double: what a user means
    if want is None or have is want:
        return value
    hint = ''
    if want is int and have is float and math.isfinite(value) and value == int(value):
        hint = f' (write {int(value)})'
    if want is float and have is int:
        hint = f' (write {value}.0)'
    if want is str and have is not None:
        hint = f" (quote it: '{value}')"
    what = _TYPE_WORDS.get(have, 'no scalar') if have is not None else 'no scalar'
    raise ValueError(f'{value!r} is {what}; expected {_TYPE_WORDS[want]}{hint}')


def typed_value(value: Any, default: Any, ints_for_doubles: bool = True) -> Any:
    """`value` in the type of `default` (int -> float for a double unless not
    `ints_for_doubles`, elementwise for lists); ValueError with the reason when the types
    differ."""
    if default is None:
        return plain(value)
    if isinstance(default, (list, tuple)):
        if not isinstance(value, list):
            raise ValueError(f'{value!r} is not a list; expected a list like {list(default)!r}')
        if not default:
            return value
        return [_scalar(item, default[0], ints_for_doubles) for item in value]
    if isinstance(value, list):
        raise ValueError(f'{value!r} is a list; expected {_TYPE_WORDS[_kind(default) or str]}')
    return _scalar(value, default, ints_for_doubles)


def check_value(name: str, value: Any, table: Table | None, where: str) -> tuple[Any, str | None]:
    """(value in the table's type, None), or (value, the problem) for a name that is not in
    `table` or a value of another type. `table` None: anything goes."""
    if table is None:
        return plain(value), None
    if name not in table:
        return plain(value), f'{where} has no parameter {name!r}{did_you_mean(name, table)}'
    try:
        return typed_value(value, table[name]), None
    except ValueError as exc:
        return plain(value), f'{where}: {name}: {exc}'


def check_assignments(
    assignments: Iterable[Assignment],
    tables: Mapping[str, Table | None],
    what: str = 'process',
) -> dict[str, dict[str, Any]]:
    """{target: {name: value}} of the assignments, checked against `tables` ({target: table};
    a None table takes any name). Every problem at once in one AssignmentError."""
    values: dict[str, dict[str, Any]] = {}
    problems = []
    for item in assignments:
        if item.target not in tables:
            known = ', '.join(tables) or 'none'
            problems.append(
                f'--set {item.text!r}: no {what} {item.target!r}'
                f'{did_you_mean(item.target, tables)} (known: {known})'
            )
            continue
        value, problem = check_value(item.name, item.value, tables[item.target], item.target)
        if problem is not None:
            problems.append(f'--set {item.text!r}: {problem}')
            continue
        values.setdefault(item.target, {})[item.name] = value
    if problems:
        raise AssignmentError(problems)
    return values


def parse_and_check(
    texts: Iterable[str], tables: Mapping[str, Table | None], what: str = 'group'
) -> dict[str, dict[str, Any]]:
    """parse_assignments + check_assignments, with every target of `tables` in the result
    (empty when nothing was set for it)."""
    parsed, problems = parse_all(texts, f'{what}.name=value')
    try:
        values = check_assignments(parsed, tables, what)
    except AssignmentError as exc:
        problems += exc.problems
        values = {}
    if problems:
        raise AssignmentError(problems)
    return {target: values.get(target, {}) for target in tables}


def dataclass_table(config_type: type) -> dict[str, Any]:
    """{field: default} of a config dataclass's settable fields (scalars and lists; None: a
    field without a plain default, any value)."""
    import dataclasses

    table: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):
        if field.default is not dataclasses.MISSING:
            default = field.default
        elif field.default_factory is not dataclasses.MISSING:
            default = field.default_factory()
        else:
            default = None
        if default is not None and not (_kind(default) or isinstance(default, list)):
            continue  # a mapping or an object (counters, learner_parameters): no setting
        if field.type in (float, 'float') and _kind(default) is int:
            default = float(default)
        table[field.name] = default
    return table


def signature_table(callable_: Any, skip: Iterable[str] = ()) -> dict[str, Any]:
    """{keyword: default} of a constructor's or function's keyword parameters."""
    import inspect

    skipped = set(skip)
    table: dict[str, Any] = {}
    for name, parameter in inspect.signature(callable_).parameters.items():
        if name in skipped or parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        default = parameter.default
        if default is inspect.Parameter.empty:
            default = None
        elif parameter.annotation in (float, 'float') and _kind(default) is int:
            default = float(default)
        table[name] = default if _kind(default) or isinstance(default, list) else None
    return table
