"""``python -m agent --plan FILE [ZENOH] [--run-id ID] [--clock C] [--no-supervisor]``: one
agent process from the plan ``fleet up`` wrote for it (see :mod:`agent.plan`)."""

import sys

from agent.node import main_plan

sys.exit(main_plan())
