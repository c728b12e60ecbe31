"""The ``fleet`` command line. Exit codes: see :data:`fleet.core.errors.EXIT_CODES`.

Each group of commands is a module with its parsers and its commands' bodies, in the order
``fleet --help`` lists them: :mod:`~fleet.cli.run` (check, sim), :mod:`~fleet.cli.view` (play,
layout, report, plot, html, animate), :mod:`~fleet.cli.make` (gen, sweep), :mod:`~fleet.cli.net`
(up, keys, acl, router) and :mod:`~fleet.cli.roles` (world, agent, supervisor); the argparse
types they share are in :mod:`~fleet.cli.args`. A command imports what it runs on when it runs,
so that ``fleet --help`` or ``fleet check`` pays for no Zenoh, numba or matplotlib.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from fleet.cli import make, net, roles, run, view
from fleet.core.errors import EXIT_CODES, BadInputError, FleetError

__all__ = ["build_parser", "main"]


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line. ``only``, the command about to run (what :func:`main` passes):
    the commands whose flags come from other modules (the roles, the router) get them only
    when they are that command, so that a role process imports no other role's module, and
    other commands none at all. ``None``: every command with its flags."""
    epilog = "exit codes:\n" + "\n".join(f"  {k:>3}  {v}" for k, v in EXIT_CODES.items())
    parser = argparse.ArgumentParser(
        prog="fleet",
        description="Emulate a networked robot fleet running the LBF controller.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run.add_parsers(sub)
    view.add_parsers(sub)
    make.add_parsers(sub)
    net.add_parsers(sub, only)
    roles.add_parsers(sub, only)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # the command argparse will pick: the first argument that is not an option (the top level
    # has no option that takes a value); none, or one it refuses, needs no command's flags
    parser = build_parser(only=next((a for a in argv if not a.startswith("-")), ""))
    args = parser.parse_args(argv)
    try:
        rc: int = args.func(args)
        return rc
    except FleetError as err:
        kind = "error" if isinstance(err, BadInputError) else "failure"
        print(f"fleet {args.command}: {kind}: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print(f"fleet {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
