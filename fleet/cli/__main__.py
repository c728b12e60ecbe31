"""``python -m fleet.cli``: the ``fleet`` command (how ``fleet up`` starts its roles)."""

import sys

from fleet.cli import main

sys.exit(main())
