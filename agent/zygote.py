"""``python -m agent.zygote``: a template agent process that ``fleet up`` forks its agents from.

Starting 100 agent processes on two cores costs each one an interpreter, its imports and its
Zenoh extension before it does anything: ~0.1 s of CPU each, seconds of a launch. The zygote
pays that once. It imports everything an agent process imports (``agent.node`` and the
``zenoh`` extension module), freezes that heap out of the collector's way (``gc.freeze``), and
then forks one child per request; the child is an agent process like one started by
``python -m agent --plan FILE``, in its own session (process group), its output in its own log.

It never opens a Zenoh session, and has no thread, so a fork is safe: forking after a
``zenoh.open()`` hangs the children (docs/architecture.md), forking before does not.

The protocol, one JSON object a line:

* stdin, from the launcher: ``{"argv": [...], "log": PATH, "name": NAME}``: fork an agent
  that runs ``python -m agent ARGV`` with its stdout and stderr in PATH (created or
  truncated), named NAME where ``ps`` and ``top`` show a process's name (``/proc/PID/comm``:
  ``agent 3``; its command line stays the zygote's);
* stdout, to the launcher: ``{"pid": N}`` for each request, in order (or ``{"error": WHY}``
  when the fork failed), and ``{"exit": N, "code": C}`` when child N has ended, its code as
  :attr:`subprocess.Popen.returncode` gives it (``-S`` for a signal S).

The zygote ends when its stdin closes (the launcher is done with it, or gone), once it has
reported every child that has ended by then; children still running live on as any agent
process would, in their own sessions. SIGTERM ends it the same way; SIGINT is ignored (a
Ctrl-C is for the launcher, which stops the run in order).
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import select
import signal
import sys
import traceback
from collections.abc import Callable
from typing import Any


def _write(fd: int, msg: dict[str, Any]) -> None:
    data = (json.dumps(msg) + "\n").encode()
    while data:
        data = data[os.write(fd, data) :]


def _child(argv: list[str], log: str, name: str, keep: tuple[int, ...]) -> int:
    """In the forked child: become an agent process of its own, then run it."""
    os.setsid()
    # its name where ps and top show one (its command line stays the zygote's)
    with contextlib.suppress(OSError), open("/proc/self/comm", "w") as comm:
        comm.write(name[:15])
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    for f in (fd, null, *keep):
        with contextlib.suppress(OSError):
            os.close(f)
    signal.set_wakeup_fd(-1)
    for s in (signal.SIGCHLD, signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)
    # the zygote's heap stays frozen: a collection in the child never walks it, so never writes
    # its pages (each write would copy a page the child shares with the zygote)
    from agent.node import main_plan

    return main_plan(argv)


def _fork(req: dict[str, Any], keep: tuple[int, ...]) -> dict[str, Any]:
    argv, log, name = req.get("argv"), req.get("log"), req.get("name", "agent")
    if not (isinstance(argv, list) and all(isinstance(a, str) for a in argv)):
        return {"error": f"argv: not a list of strings: {argv!r}"}
    if not isinstance(log, str):
        return {"error": f"log: not a path: {log!r}"}
    if not isinstance(name, str):
        return {"error": f"name: not a string: {name!r}"}
    try:
        pid = os.fork()
    except OSError as err:
        return {"error": f"fork: {err}"}
    if pid == 0:  # the child: never returns to the zygote's loop
        code = 3
        try:
            code = _child(argv, log, name, keep)
        except SystemExit as err:  # argparse's exit 2, a role's sys.exit
            code = err.code if isinstance(err.code, int) else 1
        except BaseException:
            traceback.print_exc()
        finally:
            with contextlib.suppress(Exception):
                sys.stdout.flush()
                sys.stderr.flush()
            os._exit(code)
    return {"pid": pid}


def _reap(out: int) -> None:
    """Report every child that has ended (without blocking)."""
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _write(out, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})


def serve(inp: int = 0, out: int = 1) -> int:
    """The zygote's loop: read requests on ``inp``, answer on ``out``, until ``inp`` closes."""
    import zenoh  # noqa: F401 - the extension module, loaded once for every child (no session)

    import agent.node  # noqa: F401 - what every agent process imports

    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stopping = False

    def on_term(signum: int, frame: Any) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, on_term)
    gc.collect()
    gc.freeze()
    # what a child closes: the zygote's own pipes (0 and 1 it replaces with dup2)
    keep = tuple(f for f in (inp, out, wake_r, wake_w) if f > 2)
    try:
        _loop(inp, out, wake_r, lambda: stopping, keep)
    except BrokenPipeError:  # the launcher is gone: nobody to report to
        return 0
    return 0


def _loop(
    inp: int, out: int, wake_r: int, stopping: Callable[[], bool], keep: tuple[int, ...]
) -> None:
    _write(out, {"ready": os.getpid()})
    buf = b""
    while not stopping():
        ready, _, _ = select.select([inp, wake_r], [], [])
        if wake_r in ready:
            with contextlib.suppress(BlockingIOError):
                os.read(wake_r, 512)
            _reap(out)
        if inp in ready:
            chunk = os.read(inp, 65536)
            if not chunk:
                break
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                if not line.strip():
                    continue
                try:
                    req = json.loads(line)
                except ValueError as err:
                    _write(out, {"error": f"not JSON: {err}"})
                    continue
                if not isinstance(req, dict):
                    _write(out, {"error": f"not an object: {req!r}"})
                    continue
                _write(out, _fork(req, keep))
    _reap(out)


if __name__ == "__main__":
    sys.exit(serve())
