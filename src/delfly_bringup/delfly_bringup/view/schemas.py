"""ros2msg schemas (the message definition text Foxglove and MCAP expect) from the installed
.msg files, so the view needs no bag library for them.

A schema is the type's own definition followed by one `MSG: pkg/Type` section per nested
type, depth first, each once; comments and blank lines are left out and every nested type is
written with its package (`std_msgs/Header`), as rosbag2 writes them.
"""

from __future__ import annotations

import re
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from delfly_ssl_learner.core.errors import ConfigurationError

from delfly_bringup.errors import BringupError
from delfly_bringup.msg_types import PRIMITIVES

SEPARATOR = '=' * 80


class SchemaError(BringupError, ConfigurationError):
    """A message definition cannot be found or read."""


def _definition_lines(package: str, name: str, kind: str = 'msg') -> list[str]:
    try:
        share = Path(get_package_share_directory(package))
    except PackageNotFoundError as exc:
        raise SchemaError(f'no package {package!r} for the schema of {package}/{name}') from exc
    path = share / kind / f'{name}.{kind}'
    try:
        text = path.read_text()
    except OSError as exc:
        raise SchemaError(f'cannot read the definition of {package}/{name}: {exc}') from exc
    lines = []
    for raw in text.splitlines():
        line = raw.split('#', 1)[0].strip()
        if line:
            lines.append(line)
    return lines


def _base_type(token: str) -> str:
    """'std_msgs/Header[]' -> 'std_msgs/Header'; 'string<=8' -> 'string'."""
    return re.split(r'[\[<]', token, maxsplit=1)[0]


def _schema(package: str, own: str, top: list[str]) -> str:
    """The schema text of the definition lines `top` of type `own`, in package `package`."""
    sections: dict[str, list[str]] = {}

    def add(pkg: str, lines_in: list[str]) -> list[str]:
        lines = []
        for line in lines_in:
            token, _, rest = line.partition(' ')
            base = _base_type(token)
            if base not in PRIMITIVES:
                nested_pkg, _, nested = base.rpartition('/')
                nested_pkg = nested_pkg or pkg  # a type of the same package
                full = f'{nested_pkg}/{nested}'
                token = full + token[len(base) :]
                if full not in sections and full != own:
                    sections[full] = []  # claimed before recursing: each type once
                    sections[full] = add(nested_pkg, _definition_lines(nested_pkg, nested))
            lines.append(f'{token} {" ".join(rest.split())}'.replace(' = ', '='))
        return lines

    main = add(package, top)
    parts = ['\n'.join(main)]
    parts += [f'{SEPARATOR}\nMSG: {full}\n' + '\n'.join(lines) for full, lines in sections.items()]
    return '\n'.join(parts) + '\n'


def typename(message_class: type) -> str:
    """'pkg/msg/Type' of a generated message class."""
    return f'{message_class.__module__.split(".")[0]}/msg/{message_class.__name__}'


def ros2msg_schema(typename: str) -> str:
    """The ros2msg schema of `typename` ('pkg/msg/Type' or 'pkg/Type')."""
    package, _, name = typename.replace('/msg/', '/').partition('/')
    return _schema(package, f'{package}/{name}', _definition_lines(package, name))


def ros2srv_schemas(typename: str) -> tuple[str, str]:
    """The ros2msg schemas of the request and the response of service `typename`
    ('pkg/srv/Type'), as foxglove_bridge advertises them."""
    package, _, name = typename.replace('/srv/', '/').partition('/')
    lines = _definition_lines(package, name, 'srv')
    if lines.count('---') != 1:
        raise SchemaError(f'{typename}: a service definition has one --- line')
    cut = lines.index('---')
    return (
        _schema(package, f'{package}/{name}_Request', lines[:cut]),
        _schema(package, f'{package}/{name}_Response', lines[cut + 1 :]),
    )
