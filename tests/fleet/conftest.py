"""Lets the tests of fleet import their shared helper modules (simhelp, schemahelp)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
