"""The argparse types and flags several commands share: whole numbers in a range, a TCP port,
a speed factor, and the live server's flags. Standard library only, so that building the
parser costs no import of the project's heavier modules."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeAlias

#: what ``ArgumentParser.add_subparsers`` returns: each command group adds its commands to it
Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"

#: ``--live`` with no port: Foxglove's default, the app's default connection URL
LIVE_PORT = 8765


def _whole_number(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    n = _whole_number(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected 1 or more, got {n}")
    return n


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: a whole number from ``lo`` to ``hi``."""

    def parse(text: str) -> int:
        n = _whole_number(text)
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"expected {lo} to {hi}, got {n}")
        return n

    return parse


def tcp_port(text: str) -> int:
    """An argparse type: a TCP port, 0 (a free one) to 65535."""
    # the roles' own check of a number >= 0, imported when a port is given (not to build)
    from fleet.net.role import non_negative_int

    v = non_negative_int(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0-65535, got {v}")
    return v


def speed(text: str) -> float:
    """An argparse type: a pace, a factor of real time above 0 and at most 1e6."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 < v <= 1e6:
        raise argparse.ArgumentTypeError(f"expected a factor > 0 and <= 1e6, got {text}")
    return v


def add_live_arguments(p: argparse.ArgumentParser, paced: bool) -> None:
    """``--live [PORT]`` and ``--live-host``; with ``paced``, ``--speed`` and ``--no-wait``."""
    p.add_argument(
        "--live",
        nargs="?",
        const=LIVE_PORT,
        type=tcp_port,
        metavar="PORT",
        help="serve the scene, log and plot channels on a Foxglove WebSocket server "
        f"(default port {LIVE_PORT}; 0: a free one); prints the URL to open",
    )
    p.add_argument(
        "--live-host",
        default="127.0.0.1",
        metavar="HOST",
        help="address the live server listens on (default 127.0.0.1; 0.0.0.0 opens it to "
        "the network)",
    )
    if paced:
        p.add_argument(
            "--speed",
            type=speed,
            default=1.0,
            metavar="F",
            help="live: F times real time (default 1)",
        )
        p.add_argument(
            "--no-wait",
            action="store_true",
            help="live: start at once (by default, when the first viewer subscribes)",
        )
