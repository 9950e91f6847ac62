"""The composed container's process (`lib/delfly_bringup/composed_nodes`): the nodes its
command line names, in one process on one executor (delfly_runtime.entry.run_nodes); the
launcher writes that line for `delfly launch --compose` (compose.py)."""

from __future__ import annotations

import importlib
import sys

from delfly_runtime.entry import NodeEntry, run_nodes
from delfly_runtime.exit_status import EXIT_USAGE

from delfly_bringup.compose import parse_members


def main(argv: list[str] | None = None) -> None:
    """The container: the nodes its command line names, in one process (run_nodes)."""
    words = sys.argv[1:] if argv is None else argv
    if not words or words[0] in ('-h', '--help'):
        print(
            'usage: composed_nodes --node MODULE [--ros-args ...] [--node MODULE ...]\n\n'
            'Several delfly-ssl nodes in one process on one executor (delfly launch '
            "--compose writes this command line): MODULE is the node's module, whose ENTRY "
            "runs it; the --ros-args after it are that node's alone."
        )
        sys.exit(0 if words else EXIT_USAGE)
    try:
        members = parse_members(words)
        entries = []
        for module, arguments in members:
            entry = getattr(importlib.import_module(module), 'ENTRY', None)
            if not isinstance(entry, NodeEntry):
                raise ValueError(f'{module} has no ENTRY (a NodeEntry) to run')
            entries.append((entry, arguments))
    except (ValueError, ImportError) as exc:
        print(f'composed_nodes: {exc}', file=sys.stderr)
        sys.exit(EXIT_USAGE)
    sys.exit(run_nodes(entries, [sys.argv[0] if sys.argv else 'composed_nodes']))


if __name__ == '__main__':
    main()
