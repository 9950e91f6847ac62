"""Make the package (and the packages below it) importable from a checkout, and the helper
modules beside the tests (link_peers, textured_vehicle) importable by the tests.

After a colcon install the packages are importable already and nothing is added.
"""

import importlib.util
import os
import sys

_SRC = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

for _package in ('delfly_hw_bridge', 'delfly_ssl_learner', 'delfly_runtime'):
    if importlib.util.find_spec(_package) is None:
        sys.path.insert(0, os.path.join(_SRC, _package))
