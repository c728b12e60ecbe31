"""Zenoh sessions: the connection flags every entry point shares, and the config they make.

Flags (as in the zenoh-python examples): ``--connect ENDPOINT`` and ``--listen ENDPOINT``
(repeatable), ``--mode peer|client|router``, ``--config FILE`` (a Zenoh JSON5 config,
applied first; the flags override it) and ``--secure DIR`` (the role's credentials from
``fleet keys``: TLS only, mutual TLS, user and password, and on a hub the access control; see
:mod:`fleet.net.identity`). Multicast scouting is always off and, unless told otherwise, a
peer listens on ``tcp/127.0.0.1:0`` only: nothing listens on other interfaces.
"""

from __future__ import annotations

import argparse
import json
import secrets
import socket
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleet.core.errors import BadInputError, TransportError

if TYPE_CHECKING:
    from fleet.net.identity import Credentials

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
#: where a secure router listens unless told otherwise
DEFAULT_SECURE_LISTEN = "tls/127.0.0.1:0"
MODES = ("peer", "client", "router")
#: how long a client keeps trying to reach its router when it opens its session
CLIENT_CONNECT_TIMEOUT_MS = 30000
CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN} for a peer)",
    )
    g.add_argument("--mode", "-m", choices=MODES, default="peer", help="zenoh mode (default peer)")
    g.add_argument(
        "--config",
        "-c",
        dest="zenoh_config",
        metavar="FILE",
        help="a Zenoh JSON5 config file, applied before the flags",
    )
    g.add_argument(
        "--secure",
        metavar="DIR",
        help="the role's credentials (fleet keys CONFIG --out DIR): TLS endpoints only, mutual "
        "TLS, user and password; a router (the hub) also enforces the access control",
    )


@dataclass(frozen=True)
class ZenohOptions:
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str = "peer"
    config_file: str | None = None
    lease_ms: int | None = None
    #: a client's open() gives up after this long without its router (default 30 s)
    connect_timeout_ms: int | None = None
    #: ``--secure``: the role's credentials, checked (None: a plain session)
    secure: Credentials | None = None
    #: the access control a secure hub (``--mode router``) enforces
    access_control: Mapping[str, Any] | None = None

    @classmethod
    def from_args(
        cls,
        args: argparse.Namespace,
        lease_ms: int | None = None,
        *,
        role: str | None = None,
        connect_timeout_ms: int | None = None,
    ) -> ZenohOptions:
        """The options of the flags; with ``--secure DIR``, ``role``'s credentials are loaded
        and checked here (a :class:`BadInputError` naming the file when they are not right)."""
        secure = None
        if getattr(args, "secure", None):
            from fleet.net.identity import load_credentials

            if role is None:
                raise BadInputError("--secure: this command has no role to take credentials for")
            secure = load_credentials(args.secure, role)
        return cls(
            connect=tuple(args.connect or ()),
            listen=tuple(args.listen or ()),
            mode=args.mode or "peer",
            config_file=getattr(args, "zenoh_config", None),
            lease_ms=lease_ms,
            connect_timeout_ms=connect_timeout_ms,
            secure=secure,
        )


def _check_endpoint(flag: str, e: str) -> None:
    proto, sep, rest = e.partition("/")
    if not sep or not proto or not rest:
        raise BadInputError(
            f"{flag}: {e!r} is not a Zenoh endpoint (expected e.g. tcp/127.0.0.1:7447)"
        )
    if proto in ("tcp", "udp", "tls", "quic"):
        port = rest.split("#", 1)[0].rpartition(":")[2]
        if not port.isdigit() or int(port) > 65535:
            raise BadInputError(
                f"{flag}: {e!r} has no valid port (expected e.g. {proto}/host:7447)"
            )


def make_config(opts: ZenohOptions) -> Any:
    """A ``zenoh.Config`` for these options. Raises :class:`BadInputError` for a bad flag."""
    import zenoh

    if opts.mode not in MODES:
        raise BadInputError(f"--mode: {opts.mode!r} is not one of {', '.join(MODES)}")
    for e in opts.connect:
        _check_endpoint("--connect", e)
    for e in opts.listen:
        _check_endpoint("--listen", e)
    if opts.secure is not None:
        from fleet.net.identity import check_endpoints

        if opts.mode == "peer":
            raise BadInputError(
                "--secure: a peer has no router to enforce the access control; run the hub "
                "(the world, or fleet router) with --mode router and the others --mode client"
            )
        check_endpoints("--connect", opts.connect)
        check_endpoints("--listen", opts.listen)
    if opts.config_file:
        path = Path(opts.config_file)
        if not path.is_file():
            raise BadInputError(f"--config: no such file {opts.config_file!r}")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as err:
            raise BadInputError(
                f"--config: {opts.config_file!r} is not a valid Zenoh config: {err}"
            ) from None
    else:
        conf = zenoh.Config()
    try:
        conf.insert_json5("mode", json.dumps(opts.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        listen = list(opts.listen)
        if not listen and opts.mode != "client" and not opts.config_file:
            listen = [DEFAULT_SECURE_LISTEN if opts.secure is not None else DEFAULT_LISTEN]
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if opts.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
            # a peer whose endpoint is not up yet retries; start fast so launches are quick
            conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
            if opts.mode == "client":
                # a client's open() fails at once if its router is not up yet, unless told to
                # keep trying: the processes of a launch start together
                timeout = opts.connect_timeout_ms or CLIENT_CONNECT_TIMEOUT_MS
                conf.insert_json5("connect/timeout_ms", json.dumps(timeout))
        if opts.lease_ms is not None:
            conf.insert_json5("transport/link/tx/lease", json.dumps(int(opts.lease_ms)))
    except Exception as err:
        raise BadInputError(f"zenoh config: {err}") from None
    if opts.secure is not None:
        from fleet.net.identity import session_settings

        if opts.mode == "router" and opts.access_control is None:
            raise BadInputError(
                "--secure: a secure router enforces the run's access control, and none was given"
            )
        settings = session_settings(
            opts.secure,
            hub=opts.mode == "router",
            connect=opts.connect,
            acl=opts.access_control,
        )
        try:
            for key, value in settings:
                conf.insert_json5(key, json.dumps(value))
        except Exception as err:
            raise BadInputError(f"--secure: zenoh config: {err}") from None
    return conf


#: hosts of an endpoint that only this machine reaches
_LOOPBACK = ("localhost", "::1", "[::1]")
#: endpoints that never leave this machine (a Unix socket is a file)
LOCAL_PROTOCOLS = ("unixsock-stream/",)


def _host(endpoint: str) -> str:
    rest = endpoint.partition("/")[2].split("#", 1)[0]
    return rest.rpartition(":")[0] or rest


def insecure_warning(opts: ZenohOptions) -> str | None:
    """The warning for a plain session on an endpoint other hosts can reach (None: secure, or
    loopback only): on a network, anyone who reaches it can read and steer the run."""
    if opts.secure is not None:
        return None
    open_to = [
        e
        for e in (*opts.connect, *opts.listen)
        if not (
            e.startswith(LOCAL_PROTOCOLS) or _host(e).startswith("127.") or _host(e) in _LOOPBACK
        )
    ]
    if not open_to:
        return None
    return (
        f"warning: {', '.join(open_to)} is reachable from other hosts and this session is not "
        "secure: anyone on that network can read every position and steer any robot (give "
        "every role --secure DIR from fleet keys; docs/security.md)"
    )


def open_session(opts: ZenohOptions) -> Any:
    """Open a Zenoh session; the caller must close it (use ``with``). A plain session on an
    endpoint other hosts can reach says so on stderr (:func:`insecure_warning`)."""
    import zenoh

    conf = make_config(opts)
    warning = insecure_warning(opts)
    if warning is not None:
        print(f"fleet: {warning}", file=sys.stderr, flush=True)
    try:
        return zenoh.open(conf)
    except Exception as err:
        where = ", ".join(opts.connect) or "nothing"
        raise TransportError(
            f"cannot open a Zenoh session ({opts.mode}, connect {where}): {err}"
        ) from None


def _ephemeral_range() -> tuple[int, int]:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range", encoding="ascii") as f:
            lo, hi = (int(v) for v in f.read().split())
        return lo, hi
    except (OSError, ValueError):
        return 32768, 60999


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free now, for a listener that another process will open a moment later.

    It is drawn below the kernel's ephemeral range, so that the many ``:0`` listeners and
    outgoing connections of a run (which take ephemeral ports) cannot grab it in between.
    """
    lo = max(1024, min(_ephemeral_range()[0], 65536) - 12000)
    hi = max(lo + 1, _ephemeral_range()[0])
    for _ in range(64):
        port = lo + secrets.randbelow(hi - lo)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # a crowded range: any
        s.bind((host, 0))
        return int(s.getsockname()[1])
