"""The learner package's nodes, view and node runtime sit below the bridges: they import
neither the simulator's nor the hardware bridge's package, and the runtime imports no bringup
(the launcher reads the runtime's exit statuses, not the other way)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'delfly_ssl_learner'
RUNTIME = sorted((PACKAGE / 'runtime').glob('*.py'))
NODES = sorted(PACKAGE.glob('*_node.py')) + sorted((PACKAGE / 'view').glob('*.py'))
ABOVE = ('delfly_sim_bridge', 'delfly_hw_bridge')


def imported(path: Path) -> set[str]:
    """Absolute names of the modules a file imports (relative ones resolved in the package)."""
    names = set()
    parts = path.relative_to(PACKAGE.parent).with_suffix('').parts
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = '.'.join(parts[: len(parts) - node.level])
                names.add(f'{base}.{node.module}' if node.module else base)
            else:
                names.add(node.module or '')
    return names


def test_the_files_are_found():
    assert {p.stem for p in RUNTIME} >= {'entry', 'executor', 'params', 'qos', 'diagnostics'}
    assert {p.stem for p in NODES} >= {'histogram_node', 'learner_node', 'view_node'}


@pytest.mark.parametrize('path', RUNTIME + NODES, ids=lambda p: p.stem)
def test_nodes_and_runtime_import_no_bridge(path):
    above = sorted(n for n in imported(path) if n.split('.')[0] in ABOVE)
    assert not above, f'{path.name} imports {above}'


@pytest.mark.parametrize('path', RUNTIME, ids=lambda p: p.stem)
def test_the_runtime_imports_no_bringup(path):
    bringup = sorted(n for n in imported(path) if n.startswith('delfly_ssl_learner.bringup'))
    assert not bringup, f'{path.name} imports {bringup}'


def test_exit_statuses_need_no_rclpy():
    assert imported(PACKAGE / 'runtime' / 'exit_status.py') == set()
