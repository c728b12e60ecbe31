"""The launcher's side of the agent zygote (``agent/zygote.py``): agent processes forked from
one template process instead of each started from nothing.

:class:`AgentPool` starts ``python -m agent.zygote`` (a child of the launcher, in its own
session), asks it for one agent process at a time and hands back a :class:`PoolChild`: the
part of :class:`subprocess.Popen`'s interface the launcher uses (``pid``, ``poll()``,
``wait(timeout)``), its exit code as the zygote reports it. A thread reads the zygote's
reports; every wait has a deadline. :meth:`AgentPool.close` waits (a deadline) for every
child's end to be reported, then ends the zygote: closing its stdin, then SIGKILL.

No Zenoh here: the pool must be started, and its children forked, before the launcher opens
its own session (the zygote never opens one).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from fleet.core.errors import LaunchError

#: s: the zygote's imports on a busy machine
READY_TIMEOUT_S = 60.0
#: s: one fork
SPAWN_TIMEOUT_S = 10.0
#: s: the zygote's end once its stdin is closed
CLOSE_TIMEOUT_S = 5.0
#: the exit code of a child whose end the zygote could not report (it died first)
UNKNOWN_EXIT = 255


class PoolChild:
    """One agent process forked by the zygote."""

    def __init__(self, pool: AgentPool, pid: int, argv: Sequence[str]) -> None:
        self.pool = pool
        self.pid = pid
        self.args = list(argv)
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None and self.pool.dead:
            self.pool.orphaned(self)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self.pool.cond:
            while self.poll() is None:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
                self.pool.cond.wait(0.1 if left is None else min(left, 0.1))
        rc = self.returncode
        return UNKNOWN_EXIT if rc is None else rc


class AgentPool:
    """The zygote and the agents it forked."""

    def __init__(self, python: str, env: Mapping[str, str], log_path: Path) -> None:
        self.log_path = log_path
        self._log: IO[bytes] = open(log_path, "wb")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(
            [python, "-m", "agent.zygote"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            start_new_session=True,
            env=dict(env),
        )
        self.cond = threading.Condition()
        self.children: dict[int, PoolChild] = {}
        self._exits: dict[int, int] = {}  # reported before the child was known here
        self._answers: list[dict[str, Any]] = []
        self.ready = False
        self.dead = False
        self._reader = threading.Thread(target=self._read, name="agent-zygote", daemon=True)
        self._reader.start()
        try:
            self._await(lambda: self.ready, READY_TIMEOUT_S, "to be ready")
        except LaunchError:
            self.close(timeout=0.0)
            raise

    def _read(self) -> None:
        out = self.proc.stdout
        try:
            for line in out if out is not None else ():
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue
                with self.cond:
                    self._take(msg)
                    self.cond.notify_all()
        finally:
            with self.cond:
                self.dead = True
                self.cond.notify_all()

    def _take(self, msg: Any) -> None:
        if not isinstance(msg, dict):
            return
        if "ready" in msg:
            self.ready = True
        elif "exit" in msg:
            pid, code = int(msg["exit"]), int(msg["code"])
            child = self.children.get(pid)
            if child is None:
                self._exits[pid] = code
            else:
                child.returncode = code
        else:
            self._answers.append(msg)

    def _await(self, done: Any, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not done():
                left = deadline - time.monotonic()
                if self.dead or left <= 0:
                    why = "it exited" if self.dead else f"no answer within {timeout:g} s"
                    raise LaunchError(
                        f"the agent zygote (pid {self.proc.pid}) failed {what}: {why}"
                        f"{self._log_tail()}"
                    )
                self.cond.wait(min(left, 0.5))

    def _log_tail(self) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace").strip()
        except OSError:
            return ""
        return "\n" + "\n".join(text.splitlines()[-10:]) if text else ""

    def request(self, req: Mapping[str, Any]) -> dict[str, Any]:
        """One request to the zygote and its answer (``{"pid": N}`` or ``{"error": WHY}``)."""
        stdin = self.proc.stdin
        if stdin is None:
            raise LaunchError("the agent zygote has no stdin")
        with self.cond:
            try:
                stdin.write((json.dumps(req) + "\n").encode())
                stdin.flush()
            except OSError as err:
                raise LaunchError(f"the agent zygote (pid {self.proc.pid}): {err}") from None
        self._await(lambda: bool(self._answers), SPAWN_TIMEOUT_S, "to answer")
        with self.cond:
            return self._answers.pop(0)

    def spawn(self, argv: Sequence[str], log: Path, name: str) -> PoolChild:
        """Fork ``python -m agent ARGV``, its output in ``log``, named ``name``."""
        ans = self.request({"argv": list(argv), "log": str(log), "name": name})
        if "pid" not in ans:
            raise LaunchError(f"the agent zygote could not fork {name}: {ans.get('error')}")
        with self.cond:
            child = PoolChild(self, int(ans["pid"]), ["python", "-m", "agent", *argv])
            self.children[child.pid] = child
            if child.pid in self._exits:
                child.returncode = self._exits.pop(child.pid)
            return child

    def orphaned(self, child: PoolChild) -> None:
        """The zygote died before it reported ``child``'s end: once the process is gone, its
        code is unknown (:data:`UNKNOWN_EXIT`)."""
        try:
            os.kill(child.pid, 0)
        except ProcessLookupError:
            child.returncode = UNKNOWN_EXIT
        except PermissionError:
            pass

    def close(self, timeout: float = CLOSE_TIMEOUT_S) -> None:
        """Wait for every child's end to be reported, then end the zygote (idempotent)."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while any(c.returncode is None for c in self.children.values()) and not self.dead:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.cond.wait(min(left, 0.1))
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        try:
            self.proc.wait(timeout=max(deadline - time.monotonic(), CLOSE_TIMEOUT_S))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=CLOSE_TIMEOUT_S)
        self._reader.join(timeout=CLOSE_TIMEOUT_S)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._log.close()
