"""Lets the tests of fleet.core import their shared helper module (schemahelp)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
