"""The networked run: ``fleet up`` (world, supervisor and agents as processes over Zenoh), and
what runs across hosts need besides the roles: ``fleet keys`` (credentials), ``fleet acl`` (the
access control) and ``fleet router`` (a hub for the roles to meet at)."""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from types import FrameType

from fleet.cli.args import Subparsers, add_live_arguments, positive_int, tcp_port
from fleet.core.errors import BadInputError


def add_parsers(sub: Subparsers, only: str | None) -> None:
    """``only``: see :func:`fleet.cli.build_parser` (the router's flags are Zenoh's, from the
    transport module, imported only for it)."""
    _add_up(sub)
    _add_keys(sub)

    p = sub.add_parser("acl", help="print the Zenoh access control generated from a scenario")
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--run-id", help="the run (default: the scenario name; '*': any run)")
    p.set_defaults(func=cmd_acl)

    p = sub.add_parser(
        "router",
        help="a Zenoh router for roles on several hosts (when there is no zenohd at hand)",
    )
    if only in (None, "router"):
        from fleet.net.session import add_zenoh_arguments

        add_zenoh_arguments(p)
    p.set_defaults(func=cmd_router)


def _add_up(sub: Subparsers) -> None:
    p = sub.add_parser("up", help="launch world, supervisor and agents as processes over Zenoh")
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--out", metavar="RUN.mcap", help="record path (default runs/<name>.mcap)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="override [network].clock")
    p.add_argument("--run-id", help="key prefix fleet/<run-id>/ (default: <name>-<random>)")
    p.add_argument(
        "--port",
        type=tcp_port,
        default=0,
        help="TCP port the world listens on (default: free)",
    )
    p.add_argument("--logs", metavar="DIR", help="keep each process's output in DIR")
    p.add_argument("--quiet", action="store_true", help="no live status")
    add_live_arguments(p, paced=False)
    p.add_argument(
        "--secure",
        nargs="?",
        const="",
        metavar="DIR",
        help="TLS, authentication and the access control (the world enforces it), with the "
        "credentials in DIR (fleet keys), or fresh ones for this run with no DIR",
    )
    p.set_defaults(func=cmd_up)


def _add_keys(sub: Subparsers) -> None:
    p = sub.add_parser(
        "keys", help="make a CA and one credential per role (world, supervisor, agents ...)"
    )
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--out", metavar="DIR", required=True, help="a new (or empty) directory")
    p.add_argument(
        "--days", type=positive_int, default=365, metavar="N", help="validity (default 365)"
    )
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="an address or name the hub (world or router) is reached at, beside localhost "
        "(repeatable); clients verify it",
    )
    p.add_argument(
        "--run-id",
        help="the run the router's access control is for (default: the scenario name; '*': any)",
    )
    p.set_defaults(func=cmd_keys)


def cmd_up(args: argparse.Namespace) -> int:
    from fleet.launcher import launch

    return launch(args)


def cmd_keys(args: argparse.Namespace) -> int:
    """``fleet keys CONFIG --out DIR``: a CA and every role's credentials (see
    :mod:`fleet.net.pki`); directories 0700, files 0600."""
    from fleet.core.config import load_scenario
    from fleet.net.pki import make_keys

    sc = load_scenario(args.config)
    out = Path(args.out)
    roles = make_keys(sc, out, days=args.days, hosts=args.host, run_id=args.run_id)
    print(
        f"{out}: a CA and the credentials of {len(roles)} roles for {sc.run.name!r}, valid "
        f"{args.days} days: {', '.join(roles)}"
    )
    print(
        f"  copy {out}/<role> to the role's host and give it --secure {out}/<role> (or the "
        f"whole {out}); the CA's private key was not kept"
    )
    return 0


def cmd_acl(args: argparse.Namespace) -> int:
    """``fleet acl CONFIG``: the access control a secure hub enforces for the scenario."""
    from fleet.core.config import load_scenario
    from fleet.net.acl import acl_text

    sc = load_scenario(args.config)
    print(acl_text(sc, args.run_id or sc.run.name, args.config), end="")
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """``fleet router --listen ENDPOINT``: a plain Zenoh router until SIGINT or SIGTERM (exit 0).
    Every role connects to it as a client; it routes any run's keys and knows nothing of them."""
    import dataclasses
    import threading

    from fleet.net.session import ZenohOptions, open_session

    if args.mode not in ("peer", "router"):
        raise BadInputError(f"--mode: fleet router runs as a router, not a {args.mode}")
    from fleet.net.acl import load_acl_file
    from fleet.net.identity import ROUTER

    opts = dataclasses.replace(ZenohOptions.from_args(args, role=ROUTER), mode="router")
    if opts.secure is not None and opts.secure.acl is not None:
        # the access control fleet keys wrote for the scenario (fleet acl prints another run's)
        opts = dataclasses.replace(opts, access_control=load_acl_file(opts.secure.acl))
    if not opts.listen and not opts.config_file:
        raise BadInputError(
            "--listen: a router needs an endpoint to listen on, e.g. tcp/0.0.0.0:7447"
        )
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    session = open_session(opts)
    try:
        where = ", ".join(opts.listen) or f"the endpoints of {opts.config_file}"
        print(f"fleet router: routing on {where}; Ctrl-C or SIGTERM stops it", flush=True)
        while not stop.wait(1.0):
            pass
    finally:
        session.close()
    print("fleet router: stopped", flush=True)
    return 0
