"""Every test is in exactly one tier, and a unit test is what its tier says.

- `unit`: a ROS-free core, no rclpy, no process (`tools/test --fast` runs it);
- `node`: rclpy in a private context, real messages, one process (`--fast` runs it too);
- `integration`: starts processes (several nodes over real DDS, a node executable, the
  `delfly` command, a killed writer, ruff and mypy).

Read from the sources with `ast` (so a test file that was not collected in this run is
checked too): each test function's tier markers (module `pytestmark`, class, function)
number exactly one, and a module with a unit test imports no rclpy, directly or through the
project's modules and the helper modules beside the tests. The tests collected in this run
are checked as pytest sees them (conftest.py notes their markers before -m deselects any).
A unit test that starts a process (itself, through a fixture or through the code it calls)
fails at run time: conftest.py refuses every way of starting one while it runs.
"""

from __future__ import annotations

import ast
import tomllib
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parent.parent
TIERS = ('unit', 'node', 'integration')
TESTPATHS = tomllib.loads((REPO / 'pyproject.toml').read_text())['tool']['pytest']['ini_options'][
    'testpaths'
]


def module_paths() -> list[Path]:
    return sorted(path for folder in TESTPATHS for path in (REPO / folder).glob('test_*.py'))


def _mark_names(node: ast.expr) -> list[str]:
    """`pytest.mark.X` or `pytest.mark.X(...)`, or a list/tuple of them -> [X, ...]."""
    if isinstance(node, ast.List | ast.Tuple):
        return [name for element in node.elts for name in _mark_names(element)]
    if isinstance(node, ast.Call):
        node = node.func
    if (
        isinstance(node, ast.Attribute)
        and isinstance(node.value, ast.Attribute)
        and node.value.attr == 'mark'
    ):
        return [node.attr]
    return []


def _pytestmark(body: list[ast.stmt]) -> list[str]:
    names = []
    for statement in body:
        if isinstance(statement, ast.Assign) and any(
            isinstance(target, ast.Name) and target.id == 'pytestmark'
            for target in statement.targets
        ):
            names += _mark_names(statement.value)
    return [name for name in names if name in TIERS]


def _decorator_tiers(node: ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) -> list[str]:
    return [name for d in node.decorator_list for name in _mark_names(d) if name in TIERS]


def tiered_tests(tree: ast.Module) -> Iterator[tuple[str, list[str]]]:
    """(name, tier markers) of every test function of a module, as pytest collects them."""
    module_tiers = _pytestmark(tree.body)
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith(
            'test'
        ):
            yield node.name, module_tiers + _decorator_tiers(node)
        elif isinstance(node, ast.ClassDef) and node.name.startswith('Test'):
            class_tiers = module_tiers + _decorator_tiers(node) + _pytestmark(node.body)
            for member in node.body:
                if isinstance(
                    member, ast.FunctionDef | ast.AsyncFunctionDef
                ) and member.name.startswith('test'):
                    yield f'{node.name}.{member.name}', class_tiers + _decorator_tiers(member)


# -- what a module imports, through the project's own modules ----------------------------------


@cache
def project_modules() -> dict[str, Path]:
    """{dotted name: file} of every module of the Python packages under src/."""
    found = {}
    for init in REPO.glob('src/*/*/__init__.py'):
        package = init.parent
        for path in package.rglob('*.py'):
            parts = list(path.relative_to(package.parent).with_suffix('').parts)
            if parts[-1] == '__init__':
                parts.pop()
            found['.'.join(parts)] = path
    return found


def imported_names(path: Path, module: str) -> set[str]:
    """Dotted names a module imports (also inside functions, relative ones resolved, and
    `pytest.importorskip('x')`), with `from a import b` giving both `a` and `a.b`."""
    is_package = path.name == '__init__.py'
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split('.')[: None if is_package else -1]
                parts = parts[: len(parts) - node.level + 1]
                base = '.'.join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ''
            names.add(base)
            names.update(f'{base}.{alias.name}' for alias in node.names)
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, 'attr', getattr(node.func, 'id', '')) == 'importorskip'
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            names.add(str(node.args[0].value))
    return names


def _modules_named(name: str) -> list[str]:
    """The project modules an import of `name` runs: it and each package above it."""
    parts = name.split('.')
    candidates = ('.'.join(parts[:end]) for end in range(1, len(parts) + 1))
    return [candidate for candidate in candidates if candidate in project_modules()]


@cache
def _imports_of(module: str) -> frozenset[str]:
    return frozenset(imported_names(project_modules()[module], module))


def rclpy_chain(names: set[str]) -> tuple[str, ...] | None:
    """How importing `names` comes to import rclpy, through the project's modules (a chain of
    names, found breadth first), or None."""
    queue: list[tuple[str, ...]] = [(name,) for name in sorted(names)]
    seen: set[str] = set()
    while queue:
        chain = queue.pop(0)
        if chain[-1].split('.')[0] == 'rclpy':
            return chain
        for module in _modules_named(chain[-1]):
            if module not in seen:
                seen.add(module)
                queue += [(*chain, name) for name in sorted(_imports_of(module))]
    return None


def rclpy_import(path: Path) -> str | None:
    """How a test module comes to import rclpy (itself, or through its helpers or the
    project's modules), or None."""
    helpers = {p.stem: p for p in path.parent.glob('*.py') if not p.stem.startswith('test_')}
    names = imported_names(path, path.stem)
    for name in list(names):
        helper = helpers.get(name.split('.')[0])
        if helper is not None:
            names |= imported_names(helper, helper.stem)
    chain = rclpy_chain(names)
    return None if chain is None else ' -> '.join(chain)


# -- the checks ------------------------------------------------------------------------------


def test_every_package_test_folder_is_a_testpath() -> None:
    folders = sorted(str(p.relative_to(REPO)) for p in REPO.glob('src/*/test') if p.is_dir())
    assert set(folders) | {'test'} == set(TESTPATHS)


def test_the_tiers_are_the_registered_markers() -> None:
    config = tomllib.loads((REPO / 'pyproject.toml').read_text())['tool']['pytest']
    registered = [line.split(':')[0] for line in config['ini_options']['markers']]
    assert set(TIERS) <= set(registered)
    assert '--strict-markers' in config['ini_options']['addopts']  # a misspelt tier is an error


def test_every_test_function_has_exactly_one_tier() -> None:
    wrong = {}
    for path in module_paths():
        tree = ast.parse(path.read_text(), str(path))
        for name, tiers in tiered_tests(tree):
            if len(tiers) != 1:
                wrong[f'{path.relative_to(REPO)}::{name}'] = tiers
    assert not wrong, f'tests without exactly one of {TIERS}: {wrong}'


def test_a_unit_test_module_imports_no_rclpy() -> None:
    wrong = {}
    for path in module_paths():
        tree = ast.parse(path.read_text(), str(path))
        if any('unit' in tiers for _, tiers in tiered_tests(tree)):
            chain = rclpy_import(path)
            if chain is not None:
                wrong[str(path.relative_to(REPO))] = chain
    assert not wrong, f'modules with unit tests that import rclpy: {wrong}'


def test_every_collected_test_carries_exactly_one_tier(
    request: pytest.FixtureRequest, collected_tiers: dict[str, list[str]]
) -> None:
    collected = collected_tiers
    assert request.node.nodeid in collected  # this run's collection was noted at all
    wrong = {nodeid: tiers for nodeid, tiers in collected.items() if len(tiers) != 1}
    assert not wrong, f'collected tests without exactly one of {TIERS}: {wrong}'


def test_the_checks_see_what_they_check() -> None:
    # The import walk finds rclpy through the project's modules, and none in a plain core.
    assert rclpy_chain({'delfly_ssl_learner.learner_node'}) is not None
    assert rclpy_chain({'delfly_runtime.errors'}) is None
    assert rclpy_chain({'delfly_ssl_learner.core.online'}) is None
    assert len(module_paths()) > 50
    assert rclpy_import(REPO / 'src/delfly_ssl_learner/test/test_learning_nodes.py')
    assert rclpy_import(REPO / 'src/delfly_ssl_learner/test/test_core_online.py') is None


def test_a_unit_test_cannot_start_a_process() -> None:
    import os
    import subprocess
    import sys

    with pytest.raises(AssertionError, match='marked unit but starts a process'):
        subprocess.run([sys.executable, '-c', 'pass'], check=False)
    with pytest.raises(AssertionError, match='marked unit but starts a process'):
        os.system('true')
