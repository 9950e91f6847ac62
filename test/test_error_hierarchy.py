"""Each package has one base exception, and every exception class it defines derives from it.

So `except HwBridgeError` (or DelflyRuntimeError, DelflySslError, SimBridgeError,
BringupError) catches exactly what that package raises on purpose, and no catch-tuple of its
error types has to be kept in step. A package's configuration errors are also the runtime's
`ConfigError`, which the node entry point ends with EXIT_CONFIG.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

pytestmark = pytest.mark.unit

BASES = {
    'delfly_runtime': ('delfly_runtime.errors', 'DelflyRuntimeError'),
    'delfly_ssl_learner': ('delfly_ssl_learner.core.errors', 'DelflySslError'),
    'delfly_sim_bridge': ('delfly_sim_bridge.errors', 'SimBridgeError'),
    'delfly_hw_bridge': ('delfly_hw_bridge.errors', 'HwBridgeError'),
    'delfly_bringup': ('delfly_bringup.errors', 'BringupError'),
}


def exception_classes(package_name: str) -> dict[str, type[BaseException]]:
    """{module.Class: class} of every exception class defined in the package's modules."""
    package = importlib.import_module(package_name)
    found = {}
    for info in pkgutil.walk_packages(package.__path__, prefix=package_name + '.'):
        if info.name.endswith('__main__'):
            continue
        module = importlib.import_module(info.name)
        for name, value in vars(module).items():
            if (
                inspect.isclass(value)
                and issubclass(value, BaseException)
                and value.__module__ == module.__name__
            ):
                found[f'{module.__name__}.{name}'] = value
    return found


@pytest.mark.parametrize('package_name', sorted(BASES))
def test_every_exception_of_the_package_derives_from_its_base(package_name):
    pytest.importorskip(package_name)
    module_name, base_name = BASES[package_name]
    base = getattr(importlib.import_module(module_name), base_name)
    classes = exception_classes(package_name)
    assert len(classes) >= 3, classes  # the walk found the package's errors at all
    strays = sorted(name for name, cls in classes.items() if not issubclass(cls, base))
    assert strays == [], f'not derived from {base_name}: {strays}'


def test_the_learners_configuration_errors_are_the_runtimes_config_error():
    # run_node catches delfly_runtime.errors.ConfigError (it imports no learner core): a core
    # ConfigurationError in a node's constructor, and the view's start errors, end with 78.
    pytest.importorskip('delfly_ssl_learner')
    from delfly_runtime.errors import ConfigError
    from delfly_ssl_learner.core.errors import ConfigurationError, DelflySslError

    assert issubclass(ConfigurationError, ConfigError)
    assert issubclass(ConfigurationError, DelflySslError)
