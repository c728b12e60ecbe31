"""The role commands, ``fleet world``, ``fleet agent`` and ``fleet supervisor``: each one
process of a networked run (what ``fleet up`` starts, or one host of a multi-host run); and
``fleet robot``, a stand-in for a real robot in the loop (world/standin.py).

Each role's flags and body live with the role, in its node module, reached by a plain import
when it is needed: a role process imports its own module only, so that an agent does not carry
the world's or the supervisor's code (and memory), and no other command imports any of them."""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable
from typing import NamedTuple, Protocol

from fleet.cli.args import Subparsers


class RoleModule(Protocol):
    """What a role's node module provides to its command."""

    def add_arguments(self, p: argparse.ArgumentParser) -> None: ...

    def main(self, args: argparse.Namespace) -> int: ...


def _world() -> RoleModule:
    import world.node

    return world.node


def _agent() -> RoleModule:
    import agent.node

    return agent.node


def _robot() -> RoleModule:
    import world.standin

    return world.standin


def _supervisor() -> RoleModule:
    import fleet.supervisor.node

    return fleet.supervisor.node


class Role(NamedTuple):
    help: str
    #: the role's node module, imported when called
    module: Callable[[], RoleModule]


#: the role commands, in the order of ``fleet --help``
ROLES = {
    "world": Role("run the world process alone (multi-host use)", _world),
    "agent": Role("run one agent process alone (multi-host use)", _agent),
    "supervisor": Role("run the recording supervisor alone (multi-host use)", _supervisor),
    "robot": Role("a stand-in for a real robot in the loop (external = true)", _robot),
}


def add_parsers(sub: Subparsers, only: str | None) -> None:
    """``only``: see :func:`fleet.cli.build_parser` (a role's flags are added, and its module
    imported, only when it is the command, or for the whole parser)."""
    for name, role in ROLES.items():
        p = sub.add_parser(name, help=role.help)
        if only in (None, name):
            role.module().add_arguments(p)
        p.set_defaults(func=functools.partial(_run, role))


def _run(role: Role, args: argparse.Namespace) -> int:
    """A role command's body: its module's ``main``."""
    return role.module().main(args)
