"""The frame every role process shares: world, agent and supervisor.

A :class:`RoleNode` owns what each of them needs and nothing more:

* the Zenoh session (:meth:`RoleNode.session`, always closed, whatever ends the process);
* the stop: SIGINT and SIGTERM set :attr:`RoleNode.stop_signal` and put a :class:`StopRequested`
  in the inbox, so every wait ends at once; the role finishes its current step and exits 130;
* the inbox: Zenoh callbacks put typed events (:class:`Sample`, :class:`Liveliness`,
  :class:`StopRequested`, or a role's own :class:`Note`) in one queue, which the role's main
  thread reads with a deadline;
* :meth:`RoleNode.decode`, the one place a payload is decoded, checked and counted as malformed;
* with ``--secure``, the origin tags (:class:`fleet.net.origin.Origin`): :meth:`RoleNode.tag`
  for what this role sends, :meth:`RoleNode.genuine` for what it receives;
* stdlib :mod:`logging` under ``fleet.<role>``, and Zenoh's own log when ``RUST_LOG`` is set.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import gc
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import TYPE_CHECKING, Any, TypeVar

from fleet.core.errors import WireError
from fleet.core.wire import Codec, Keys, check_run_id
from fleet.net.session import ZenohOptions, open_session

if TYPE_CHECKING:
    from fleet.core.config import Scenario
    from fleet.net.origin import Origin

T = TypeVar("T")
#: the exit code of a role stopped by SIGINT or SIGTERM
EXIT_STOPPED = 130


@dataclass(frozen=True, slots=True)
class Sample:
    """A data message as it arrived: its key, its bytes and the wall time it came."""

    key: str
    payload: bytes
    wall_ns: int
    #: the Zenoh attachment (with ``--secure``: the sender's origin tag)
    attachment: bytes | None = None


@dataclass(frozen=True, slots=True)
class Liveliness:
    """A liveliness token appeared (``up``) or went: ``role`` is world, supervisor or agent."""

    role: str
    id: int | None
    up: bool


@dataclass(frozen=True, slots=True)
class StopRequested:
    """SIGINT or SIGTERM arrived."""

    signum: int


class Note:
    """Base of a role's own inbox events, put by its own callbacks (typed, never a sentinel)."""

    __slots__ = ()


InboxEvent = Sample | Liveliness | StopRequested | Note


def setup_logging(level: str | None = None) -> None:
    """Log lines ``HH:MM:SS.mmm [role] message`` to stderr (the host's clock, so that the logs
    of a run's processes line up); ``FLEET_LOG`` sets the level (default INFO). With
    ``RUST_LOG`` set, Zenoh's own log goes to stdout at that level."""
    logging.basicConfig(
        stream=sys.stderr,
        level=(level or os.environ.get("FLEET_LOG", "INFO")).upper(),
        format="%(asctime)s.%(msecs)03d [%(name)s] %(message)s",
        datefmt="%H:%M:%S",
        force=True,
    )
    if os.environ.get("RUST_LOG"):
        import zenoh

        zenoh.try_init_log_from_env()  # type: ignore[no-untyped-call]


#: how long after the Python stacks of a hang report its threads as the kernel sees them come
NATIVE_AFTER_S = 0.5


class HangReport:
    """A watchdog on a loop that must move: when :meth:`kick` has not been called for
    ``limit`` seconds, every thread's stack goes to stderr (``faulthandler``, which needs no
    GIL, so it also shows a thread that holds it), once; the process goes on. ``kick`` re-arms
    at most every ``limit / 4`` s, so it costs next to nothing per step.

    Entered (``with``), it also writes, at the same moment, every thread of the process as the
    kernel sees it: its name (Zenoh names its own: ``rx-0``, ``tx-0``, ``net-0`` ...), its
    state, where it sleeps in the kernel (``wchan``) and the top of its kernel stack, so that a
    thread held in a system call (a TCP close lingering, a futex) shows too, not only the
    Python ones."""

    def __init__(self, limit: float) -> None:
        if not limit > 0:
            raise ValueError(f"HangReport: limit must be > 0, got {limit!r}")
        self.limit = limit
        self._armed_at = -math.inf
        self._kicked_at = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        try:
            self._fd: int | None = sys.stderr.fileno()
        except (AttributeError, OSError, ValueError):
            self._fd = None  # no real stderr (embedded): nothing to write the stacks to

    def kick(self) -> None:
        now = time.monotonic()
        self._kicked_at = now
        if self._fd is not None and now - self._armed_at >= self.limit / 4:
            faulthandler.dump_traceback_later(self.limit, repeat=False, file=self._fd)
            self._armed_at = now

    def cancel(self) -> None:
        if self._fd is not None:
            faulthandler.cancel_dump_traceback_later()
        self._armed_at = -math.inf
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._thread = None

    def _watch(self) -> None:
        reported = False
        # half a second after faulthandler's dump, so that the two never interleave
        after = self.limit + NATIVE_AFTER_S
        while not self._stop.wait(min(1.0, self.limit / 4)):
            idle = time.monotonic() - self._kicked_at
            if idle < after:
                reported = False
            elif not reported and self._fd is not None:
                reported = True
                with contextlib.suppress(OSError):
                    os.write(self._fd, native_threads(idle).encode())

    def __enter__(self) -> HangReport:
        self._stop.clear()
        if self._fd is not None:
            self._thread = threading.Thread(target=self._watch, name="hang-report", daemon=True)
            self._thread.start()
        self.kick()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cancel()


def native_threads(idle: float, pid: int | str = "self", frames: int = 6) -> str:
    """Every thread of a process as the kernel sees it (/proc): tid, name, state, where it
    sleeps, and the top of its kernel stack (when the kernel shows it)."""
    base = f"/proc/{pid}/task"
    out = [f"hang report: the loop has not moved for {idle:.1f} s; its threads in the kernel:"]
    try:
        tids = sorted(os.listdir(base), key=int)
    except OSError as err:
        return f"{out[0]} (cannot list them: {err})\n"
    for tid in tids:
        t = f"{base}/{tid}"

        def read(name: str, t: str = t) -> str:
            try:
                with open(f"{t}/{name}", encoding="ascii", errors="replace") as f:
                    return f.read()
            except OSError:
                return ""

        state = read("stat").rpartition(")")[2].split()[:1]
        stack = [ln.split("] ", 1)[-1].split("+", 1)[0] for ln in read("stack").splitlines()]
        out.append(
            f"  {tid:>7} {read('comm').strip():<16} {''.join(state) or '?'} "
            f"{read('wchan').strip() or '-':<24} {' < '.join(stack[:frames])}"
        )
    return "\n".join(out) + "\n"


def new_inbox() -> queue.Queue[Any]:
    """A process's inbox: ``queue.Queue``, never ``queue.SimpleQueue``. On CPython 3.11,
    ``SimpleQueue.get(timeout=...)`` re-computes its timeout after a wake-up that found the
    queue empty (its lock left free by an earlier get, or a signal handler run in the middle
    of the wait) and waits again; if the deadline has passed by then, the timeout is negative,
    and a negative timeout means for ever: until the next put. A realtime world waits with
    timeouts of microseconds, hundreds of times a second, so a preemption of a millisecond at
    the wrong point was enough: gdb on a world stalled for 42 s showed
    ``PyThread_acquire_lock_timed(..., microseconds=-1472)`` under ``SimpleQueue.get``, while
    the agents, waiting for its next observation, put nothing. ``Queue.get`` waits on a
    condition whose lock checks its deadline (tests/fleet/net/test_role.py shows the signal
    case)."""
    return queue.Queue()


class RoleNode:
    """The shared frame of a role process; see the module docstring."""

    def __init__(
        self, name: str, keys: Keys, opts: ZenohOptions, ids: tuple[int, ...] = ()
    ) -> None:
        self.name = name
        self.keys = keys
        self.opts = opts
        self.log = logging.getLogger(name)
        self.inbox: queue.Queue[InboxEvent] = new_inbox()
        self.malformed = 0
        self.stop_signal: int | None = None
        #: ``--secure``: the origin keys this role tags with and checks by (None: no tags)
        self.origin: Origin | None = None
        if opts.secure is not None:
            from fleet.net.origin import Origin

            self.origin = Origin.of(opts.secure, ids)
            self.log.info(
                "secure: %s's credentials from %s (valid until %s UTC), TLS only",
                opts.secure.role,
                opts.secure.dir,
                f"{opts.secure.not_after:%Y-%m-%d %H:%M}",
            )

    # ---- origin tags (--secure) ----
    def tag(self, role: str, key: str, payload: bytes) -> bytes | None:
        """The attachment of a message this process sends ``role`` (or as ``role``) on
        ``key``: its origin tag, or None on a run without ``--secure``."""
        return None if self.origin is None else self.origin.tag(role, key, payload)

    def genuine(self, role: str, key: str, payload: bytes, attachment: bytes | None) -> bool:
        """Did ``role`` send this (or, for the world, was it sent to ``role``)? Always true
        without ``--secure``; else the tag must be right. A receiver counts a false as
        malformed and drops the message."""
        return self.origin is None or self.origin.valid(role, key, payload, attachment)

    # ---- the stop ----
    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.stop_signal = signum
        self.inbox.put(StopRequested(signum))

    def install_signals(self) -> None:
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, self._on_signal)

    @property
    def stopping(self) -> bool:
        return self.stop_signal is not None

    # ---- the session and the inbox ----
    @contextmanager
    def session(self) -> Iterator[Any]:
        s = open_session(self.opts)
        try:
            yield s
        finally:
            s.close()

    def on_sample(self, sample: Any) -> None:
        """A Zenoh callback: enqueue only (Zenoh threads must not block or call Zenoh)."""
        att = sample.attachment
        self.inbox.put(
            Sample(
                str(sample.key_expr),
                sample.payload.to_bytes(),
                time.time_ns(),
                None if att is None else att.to_bytes(),
            )
        )

    def on_alive(self, sample: Any) -> None:
        who = self.keys.parse_alive(str(sample.key_expr))
        if who is not None:
            self.inbox.put(Liveliness(who[0], who[1], "PUT" in str(sample.kind)))

    @staticmethod
    def settle_heap() -> None:
        """Called once start-up is done: what it made (modules, the scenario or plan, the law)
        lives for the whole run, so it goes out of the collector's way (``gc.freeze``), and a
        full collection during the run scans the run's own objects only. Unfrozen, one took
        ~13 ms over an agent's ~38,000 start-up objects: at N = 100 in real time such pauses
        made 864 of 50,100 commands late in 25 s; frozen, none (docs/benchmarks.md)."""
        gc.collect()
        gc.freeze()

    def get(self, timeout: float) -> InboxEvent | None:
        """The next inbox event, or None when ``timeout`` (s) passes first."""
        try:
            return self.inbox.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    def get_nowait(self) -> InboxEvent | None:
        try:
            return self.inbox.get_nowait()
        except queue.Empty:
            return None

    def decode(self, payload: bytes, codec: Codec[T]) -> T | None:
        """The message, or None (counted in :attr:`malformed`) if it does not decode as one of
        the types this receiver accepts."""
        try:
            return codec.decode(payload)
        except WireError as err:
            self.malformed += 1
            self.log.debug("malformed message dropped: %s", err)
            return None


@dataclass(frozen=True)
class RoleArgs:
    """What every single-role entry point starts from."""

    sc: Scenario
    keys: Keys
    clock: str
    opts: ZenohOptions


def role_args(args: argparse.Namespace, role: str) -> RoleArgs:
    """Logging, the scenario, the run id, the clock and the Zenoh options of a role command;
    ``role`` names the credentials ``--secure`` takes (``world``, ``agent-3``, ...). A client
    keeps trying to reach its router for ``[network] ready_timeout``."""
    from fleet.core.config import load_scenario

    setup_logging()
    sc = load_scenario(args.config)
    return RoleArgs(
        sc=sc,
        keys=Keys(check_run_id(args.run_id or sc.run.name)),
        clock=args.clock or sc.network.clock,
        opts=ZenohOptions.from_args(
            args,
            lease_ms=sc.network.lease_ms,
            role=role,
            connect_timeout_ms=int(sc.network.ready_timeout * 1000),
        ),
    )


def non_negative_int(text: str) -> int:
    """An argparse type: a whole number >= 0, refused with the value named."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {v}")
    return v


def add_role_arguments(p: argparse.ArgumentParser) -> None:
    """The flags every role command shares: the scenario, the run id, the clock, Zenoh's."""
    from fleet.net.session import add_zenoh_arguments

    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--run-id", help="key prefix fleet/<run-id>/ (default: the scenario name)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="override [network].clock")
    add_zenoh_arguments(p)


def run(node: RoleNode, body: Callable[[], int]) -> int:
    """Run a role's main loop with its signal handlers; a stop by signal exits 130."""
    node.install_signals()
    rc = body()
    if node.stopping:
        node.log.info("stopped by signal %d", node.stop_signal)
        return EXIT_STOPPED
    return rc
