"""The bringup tests' helper modules beside them (view_harness, ws_peer) are importable."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
