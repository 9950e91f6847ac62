"""`delfly interface show|list|package`: message and service definitions from the installed
share/<package>/{msg,srv}/ files, like ros2 interface (no rclpy: the files are read as text).

`show` prints the definition as written (comments included) and expands every nested type
below its field with one tab per level, without comments (`--all-comments` keeps them,
`--no-comments` drops them everywhere), which is what ros2 interface show does in Jazzy.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from delfly_bringup.errors import BringupError
from delfly_bringup.msg_types import PRIMITIVES

KINDS = ('msg', 'srv', 'action')
_FIELD = re.compile(r'^\s*([A-Za-z0-9_/]+)(?:<=\d+)?(\[[^\]]*\])?\s+[A-Za-z_]')


class InterfaceError(BringupError):
    """The type is malformed or not installed."""


def _prefixes() -> list[Path]:
    paths = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    return paths or [Path(sys.prefix)]


def interface_file(type_name: str) -> Path:
    """pkg/msg/Type (or pkg/Type: msg, then srv, then action) -> its definition file."""
    parts = type_name.split('/')
    kinds: tuple[str, ...]
    if len(parts) == 3 and parts[1] in KINDS:
        package, kinds, name = parts[0], (parts[1],), parts[2]
    elif len(parts) == 2:
        package, kinds, name = parts[0], KINDS, parts[1]
    else:
        raise InterfaceError(f'{type_name!r} is not an interface type (pkg/msg/Type)')
    for prefix in _prefixes():
        for kind in kinds:
            path = prefix / 'share' / package / kind / f'{name}.{kind}'
            if path.is_file():
                return path
    raise InterfaceError(f'unknown interface {type_name} (no share/{package}/ file on the path)')


def _strip_comment(line: str) -> str:
    """The line without its comment ('#' outside a string default)."""
    quote = None
    for index, char in enumerate(line):
        if char in '\'"':
            quote = None if quote == char else (quote or char)
        elif char == '#' and quote is None:
            return line[:index].rstrip()
    return line.rstrip()


def _nested(line: str, package: str) -> str | None:
    """The message type a field line refers to (pkg/msg/Type), None for primitives."""
    match = _FIELD.match(_strip_comment(line))
    if match is None:  # blank, comment or separator (constants are primitives, below)
        return None
    base = match.group(1)
    if base in PRIMITIVES:
        return None
    if base == 'Header':
        return 'std_msgs/msg/Header'
    if '/' in base:
        pkg, _, name = base.rpartition('/')
        return f'{pkg.split("/")[0]}/msg/{name}'
    return f'{package}/msg/{base}'


def definition_lines(
    path: Path, package: str, depth: int, comments: bool, all_comments: bool
) -> list[str]:
    """The lines of one definition file, nested types expanded one tab deeper."""
    lines: list[str] = []
    keep_comments = all_comments or (comments and depth == 0)
    for raw in path.read_text(encoding='utf-8').splitlines():
        line = raw.rstrip() if keep_comments else _strip_comment(raw)
        if not line.strip() and not keep_comments:
            continue
        lines.append('\t' * depth + line)
        if line.strip() == '---':
            continue
        nested = _nested(raw, package)
        if nested is not None:
            inner = interface_file(nested)
            lines += definition_lines(
                inner, nested.split('/')[0], depth + 1, comments, all_comments
            )
    return lines


def show(type_name: str, comments: bool = True, all_comments: bool = False) -> str:
    """The text `interface show` prints for one type."""
    path = interface_file(type_name)
    return '\n'.join(definition_lines(path, type_name.split('/')[0], 0, comments, all_comments))


def installed_interfaces() -> dict[str, list[str]]:
    """kind -> sorted pkg/kind/Type of every installed definition."""
    found: dict[str, set[str]] = {kind: set() for kind in KINDS}
    for prefix in _prefixes():
        share = prefix / 'share'
        if not share.is_dir():
            continue
        for kind in KINDS:
            for path in share.glob(f'*/{kind}/*.{kind}'):
                found[kind].add(f'{path.parent.parent.name}/{kind}/{path.stem}')
    return {kind: sorted(names) for kind, names in found.items()}


def run_interface_command(args: argparse.Namespace) -> int:
    """Run one `delfly interface` verb; an unknown type is one line and status 1."""
    try:
        if args.verb == 'show':
            print(show(args.type, comments=not args.no_comments, all_comments=args.all_comments))
            return 0
        listing = installed_interfaces()
        titles = {'msg': 'Messages', 'srv': 'Services', 'action': 'Actions'}
        if args.verb == 'package':
            names = [n for kind in KINDS for n in listing[kind] if n.split('/')[0] == args.package]
            if not names:
                raise InterfaceError(f'package {args.package!r} has no interfaces on the path')
            print('\n'.join(names))
            return 0
        for kind in KINDS:
            if listing[kind]:
                print(f'{titles[kind]}:')
                print('\n'.join(f'    {name}' for name in listing[kind]))
        return 0
    except InterfaceError as exc:
        print(f'delfly interface {args.verb}: {exc}', file=sys.stderr)
        return 1
