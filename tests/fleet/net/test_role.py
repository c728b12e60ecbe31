"""The role frame's hang report: a real process, its real stderr.

No test here waits for time to pass: the hung child waits for the test (on its stdin) until the
report is on its stderr, and a cancelled report is shown gone by its watchdog thread, which
``faulthandler`` ends on cancel (the child counts its own threads in /proc)."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import textwrap
import threading

import pytest

from fleet.net.role import HangReport, native_threads

DEADLINE_S = 60.0


def child(body: str) -> subprocess.Popen[str]:
    code = "import sys, os\nfrom fleet.net.role import HangReport\n" + textwrap.dedent(body)
    return subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def lines(stream: object) -> queue.Queue[str]:
    """The stream's lines, as they come, read by a thread of their own."""
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in stream:  # type: ignore[attr-defined]
            q.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return q


def wait_line(q: queue.Queue[str], want: str, seen: list[str]) -> None:
    """Read lines until one holds ``want``; fails at the deadline with what came."""
    while True:
        try:
            line = q.get(timeout=DEADLINE_S)
        except queue.Empty:
            raise AssertionError(f"no line with {want!r} in {DEADLINE_S} s: {seen}") from None
        seen.append(line)
        if want in line:
            return


def test_a_loop_that_stops_moving_gets_every_threads_stack_on_stderr() -> None:
    # the child's loop kicks once, then hangs in a function of its own (reading its stdin)
    # until the test has seen the report, which names that function; it then goes on
    p = child(
        """
        def stuck_in_here():
            sys.stdin.readline()

        with HangReport(0.3) as hang:
            hang.kick()
            stuck_in_here()
        print("went on", flush=True)
        """
    )
    assert p.stdin is not None
    err = lines(p.stderr)
    seen: list[str] = []
    try:
        # the Python stacks (faulthandler), and every thread as the kernel sees it (the
        # watchdog thread), in either order
        for want in ("Timeout", "stuck_in_here", "hang report: the loop has not moved for"):
            if not any(want in line for line in seen):
                wait_line(err, want, seen)
        # its main thread among them, by tid (= its pid), asleep on its read
        if not any(ln.split()[:1] == [str(p.pid)] for ln in seen):
            wait_line(err, f" {p.pid} ", seen)
        (main,) = [ln.split() for ln in seen if ln.split()[:1] == [str(p.pid)]]
        assert main[2] == "S", seen
        p.stdin.write("go on\n")
        p.stdin.flush()
        out, _ = p.communicate(timeout=DEADLINE_S)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(DEADLINE_S)
    assert p.returncode == 0, seen
    assert "went on" in out


def test_a_cancelled_report_stays_silent() -> None:
    # armed, the report has a watchdog thread; cancelled, that thread is told to end, and
    # cancel() waits until it has let go (so it can never write): the child sees its thread
    # count back to what it was (the OS thread's exit follows at once; the child waits for it,
    # with a deadline), and stderr is empty
    p = child(
        """
        import time

        def threads():
            return len(os.listdir("/proc/self/task"))

        before = threads()
        hang = HangReport(0.3)
        hang.kick()
        armed = threads()
        hang.cancel()
        deadline = time.monotonic() + 30
        while threads() != before and time.monotonic() < deadline:
            time.sleep(0.001)
        print(before, armed, threads(), flush=True)
        """
    )
    out, err = p.communicate(timeout=DEADLINE_S)
    before, armed, after = (int(v) for v in out.split())
    assert p.returncode == 0, err
    assert armed == before + 1, "kick() started no watchdog thread"
    assert after == before, "cancel() left the watchdog thread running"
    assert "Timeout" not in err, err


def test_native_threads_names_each_thread_its_state_and_where_it_sleeps() -> None:
    # a child asleep on its stdin: one thread, in state S, named by its command
    p = subprocess.Popen(
        [sys.executable, "-c", "import sys; sys.stdin.readline()"],
        stdin=subprocess.PIPE,
        text=True,
    )
    try:
        for _ in range(2000):  # until it sleeps in its read (polled, bounded)
            report = native_threads(15.0, p.pid)
            if f" {p.pid} " in report and " S " in report:
                break
        lines_ = report.splitlines()
        assert (
            lines_[0]
            == "hang report: the loop has not moved for 15.0 s; its threads in the kernel:"
        )
        (main,) = [ln for ln in lines_[1:] if ln.split()[0] == str(p.pid)]
        assert main.split()[1].startswith("python") and main.split()[2] == "S", report
    finally:
        assert p.stdin is not None
        p.stdin.write("\n")
        p.stdin.close()
        p.wait(DEADLINE_S)
    assert "cannot list them" in native_threads(1.0, 2**22 + 7)  # no such process


def test_a_limit_that_is_not_positive_is_refused() -> None:
    with pytest.raises(ValueError, match="limit"):
        HangReport(0.0)


# ---- the inbox: a wait that ends at its deadline, whatever interrupts it ----------------------


def test_an_inbox_wait_interrupted_by_a_slow_signal_handler_still_ends_at_its_deadline() -> None:
    """A signal whose handler outlasts the wait's deadline lands in the middle of the wait.
    CPython 3.11's ``SimpleQueue.get(timeout=...)`` then waits again with a negative timeout,
    which means for ever (here: until the put 10 s later; in a world, 42 s until the agents
    gave up). The role's inbox (``new_inbox``) ends the wait: Empty, and the late put is left
    for the next get."""
    from fleet.net.role import new_inbox

    inbox = new_inbox()
    main = threading.main_thread().ident
    assert main is not None and threading.current_thread().ident == main
    handled = threading.Event()

    def slow_handler(signum: int, frame: object) -> None:
        handled.wait(0.5)  # a handler that takes longer than the wait had left
        handled.set()

    previous = signal.signal(signal.SIGUSR1, slow_handler)
    interrupt = threading.Timer(0.01, signal.pthread_kill, (main, signal.SIGUSR1))
    late = threading.Timer(10.0, inbox.put, ("late",))
    try:
        interrupt.start()
        late.start()
        with pytest.raises(queue.Empty):
            inbox.get(timeout=0.2)
        assert handled.is_set(), "the signal never came: the wait was not interrupted"
    finally:
        interrupt.cancel()
        late.cancel()
        signal.signal(signal.SIGUSR1, previous)


def test_settling_the_heap_takes_start_up_out_of_the_collectors_way() -> None:
    """RoleNode.settle_heap (every role calls it when its start-up is done): the objects alive
    then are frozen, so a full collection afterwards scans only what the run makes."""
    import gc

    from fleet.net.role import RoleNode

    gc.unfreeze()
    try:
        kept = [[n] for n in range(1000)]  # start-up's objects, alive for the run
        assert gc.get_freeze_count() == 0
        assert all(gc.is_tracked(o) for o in kept)
        RoleNode.settle_heap()
        assert gc.get_freeze_count() >= len(kept)
        # no generation holds them any more: a collection does not scan them
        ids = {id(o) for o in kept}
        assert not any(id(o) in ids for o in gc.get_objects())
        made = [[n] for n in range(10)]  # what the run makes is collected as ever
        assert any(o is made[0] for o in gc.get_objects())
    finally:
        gc.unfreeze()
