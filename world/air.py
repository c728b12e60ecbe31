"""The air: broadcasts that take time, wait in queues, collide and are corrupted
(``[links] bitrate``, ``header_bytes``, ``queue``, ``mac``; ``ber`` is per message, in
:mod:`world.radio`). No I/O; used by :mod:`world.radio` when ``bitrate`` > 0.

Each step k, every radio that is on puts one broadcast in its queue: its agent's position at
step k, ``position_bytes(id) + header_bytes`` bytes (:func:`fleet.core.wire.position_bytes`),
which takes ``tau = 8 bytes / bitrate`` s of air. A radio sends one broadcast at a time, the
oldest first; a queue holds ``queue`` broadcasts waiting, and a new one past that drops the
oldest (``queued_drop``, on each of the sender's links in range). A broadcast is heard by every
allowed hearer in range at the step it ends in; its delay is the time from its step to its end
(waiting plus air time), plus the link's latency and jitter.

Medium access (``mac``):

* ``"none"``: every radio has the air to itself: a broadcast starts when it is queued (at its
  step's time) or when the radio's previous one ends. Nothing collides; only capacity bites.
* ``"aloha"``: as "none", but each radio's broadcast of step k is ready at a uniformly random
  time within the step (robots' clocks are not aligned), and two broadcasts that overlap in
  time are lost at every receiver in range of both senders (a radio sending cannot receive:
  half duplex). For n other radios in range of a receiver, each with one broadcast a step,
  a broadcast gets through with probability ``(1 - 2 tau / dt)^n`` (unslotted ALOHA's
  ``exp(-2G)`` per contender for a load ``G = tau / dt``).
* ``"csma"``: as "aloha", but a radio first listens: if a broadcast of a radio in its range is
  on the air (one that began at least a :data:`SLOT` earlier: sensing takes a slot), it
  defers until that ends, then waits :data:`DIFS` and a back-off of a uniform whole number of
  slots in ``[0, CW)``, and listens again. Broadcasts are never acknowledged, so never
  retried, and the window never doubles (802.11's broadcast rules; the constants are
  802.11a/g's OFDM ones). Two radios that hear each other collide only when they start within
  a slot; hidden terminals (two senders out of each other's range, with a receiver between)
  still collide.

Time is the run's sim time, continuous within a step. Whether a broadcast collided is
settled at the step it ends in, against every broadcast that overlapped it; who is in range
of whom is judged at the positions of that step. Each radio draws its ready times and
back-offs from a stream of its own, seeded from ``[run] seed`` and its id, so the air never
moves a link's own draws.
"""

from __future__ import annotations

import heapq
import random
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fleet.core.config import LinksConfig
from fleet.core.wire import position_bytes

#: s: the time a radio takes to sense a broadcast, and the back-off's unit (802.11a/g)
SLOT = 9e-6
#: s: what a deferring radio waits after the air goes idle, before its back-off (802.11a/g)
DIFS = 34e-6
#: slots: the contention window; a back-off is uniform in [0, CW) slots (802.11a/g CWmin + 1)
CW = 16


def air_stream(seed: int, agent_id: int) -> random.Random:
    """The air's stream of one radio: its ready times and back-offs."""
    return random.Random(f"fleet/air/{seed}/{agent_id}")


def broadcast_bits(links: LinksConfig, agent_id: int) -> int:
    """The bits of one broadcast of this agent: its position as the wire encodes it, plus
    ``header_bytes``."""
    return 8 * (position_bytes(agent_id) + links.header_bytes)


def packet_error_rate(ber: float, bits: int) -> float:
    """PER = 1 - (1 - ber)^bits: the chance that a message of ``bits`` has a bit error."""
    return 1.0 - (1.0 - ber) ** bits


@dataclass
class Tx:
    """One broadcast on the air: the sender (its layout index), the step its position is of,
    the position, and when it starts and ends (s)."""

    sender: int
    step: int
    x: float
    y: float
    start: float
    end: float
    settled: bool = False


class Air:
    """Queue each step's broadcasts, put them on the air, and settle which collided."""

    def __init__(
        self,
        links: LinksConfig,
        ids: Sequence[int],
        seed: int,
        dt: float,
        wireless_range: float,
    ) -> None:
        if links.bitrate <= 0.0:
            raise ValueError("the air needs links.bitrate > 0")
        self.mac = links.mac
        self.dt = dt
        self._range2 = wireless_range * wireless_range
        n = len(ids)
        self.bits = [broadcast_bits(links, i) for i in ids]
        self.tau = [b / links.bitrate for b in self.bits]
        self._tau_max = max(self.tau)
        self._cap = links.queue
        self._rng = [air_stream(seed, i) for i in ids]
        #: per radio, broadcasts waiting: (ready time, step, x, y)
        self._queue: list[deque[tuple[float, int, float, float]]] = [deque() for _ in ids]
        self._busy = [0.0] * n  # when each radio's last broadcast ends
        #: on the air or recently: every broadcast a later one could still overlap
        self._air: list[Tx] = []
        #: csma: (time, sequence, radio) of each radio's next try
        self._tries: list[tuple[float, int, int]] = []
        self._trying = [False] * n
        self._seq = 0
        #: broadcasts each radio put on the air so far
        self.on_air = [0] * n

    def step(
        self, k: int, positions: Sequence[Sequence[float]], live: Sequence[bool]
    ) -> tuple[list[Tx], np.ndarray | None, list[int]]:
        """Queue step k's broadcast of every live radio, put on the air what starts before
        step k + 1, and settle what ends by then. Returns the settled broadcasts (in the order
        they ended), which receivers each was lost to in a collision (a (broadcasts x agents)
        bool array, None for ``mac = "none"``), and the radios whose queue dropped one."""
        dt = self.dt
        t0, t1 = k * dt, (k + 1) * dt
        dropped: list[int] = []
        contended = self.mac != "none"
        for a, q in enumerate(self._queue):
            if not live[a]:
                continue
            ready = t0 + self._rng[a].random() * dt if contended else t0
            if len(q) >= self._cap:
                q.popleft()
                dropped.append(a)
            p = positions[a]
            q.append((ready, k, p[0], p[1]))
        # who is in range of whom: only a shared air ("aloha", "csma") asks
        near = self._near(positions) if contended else None
        if near is not None and self.mac == "csma":
            self._listen(t1, live, near)
        else:
            self._send_when_ready(t1, live)
        settled = sorted(
            (tx for tx in self._air if not tx.settled and tx.end <= t1), key=lambda tx: tx.end
        )
        hit = None if near is None else self._collisions(settled, near)
        for tx in settled:
            tx.settled = True
        horizon = t1 - self._tau_max
        self._air = [tx for tx in self._air if not (tx.settled and tx.end <= horizon)]
        return settled, hit, dropped

    def _near(self, positions: Sequence[Sequence[float]]) -> np.ndarray:
        """Who is in range of whom at these positions (only the contended macs need it), each
        radio of itself too: half duplex, a radio sending hears nothing else."""
        xy = np.array([(p[0], p[1]) for p in positions], dtype=np.float64).reshape(-1, 2)
        dx = xy[:, 0][:, None] - xy[:, 0][None, :]
        dy = xy[:, 1][:, None] - xy[:, 1][None, :]
        near = dx * dx + dy * dy < self._range2
        np.fill_diagonal(near, True)
        return near

    def _put(self, a: int, start: float) -> None:
        _ready, k, x, y = self._queue[a].popleft()
        end = start + self.tau[a]
        self._air.append(Tx(a, k, x, y, start, end))
        self._busy[a] = end
        self.on_air[a] += 1

    def _send_when_ready(self, t1: float, live: Sequence[bool]) -> None:
        """none and aloha: each radio sends its queue in order, back to back."""
        for a, q in enumerate(self._queue):
            if not live[a]:
                continue
            while q:
                start = max(self._busy[a], q[0][0])
                if start >= t1:
                    break
                self._put(a, start)

    def _listen(self, t1: float, live: Sequence[bool], near: np.ndarray) -> None:
        """csma: every radio's tries, in time order, up to ``t1``."""
        for a, q in enumerate(self._queue):
            if q and live[a] and not self._trying[a]:
                self._try_at(a, max(self._busy[a], q[0][0]))
        tries = self._tries
        while tries and tries[0][0] < t1:
            at, _seq, a = heapq.heappop(tries)
            self._trying[a] = False
            if not live[a] or not self._queue[a]:
                continue  # tries again once it is on (with a queue) at the next step
            row = near[a]
            busy_until = -1.0
            for tx in self._air:
                if tx.sender != a and row[tx.sender] and tx.start + SLOT <= at < tx.end:
                    busy_until = max(busy_until, tx.end)
            if busy_until >= 0.0:
                backoff = self._rng[a].randrange(CW) * SLOT
                self._try_at(a, busy_until + DIFS + backoff)
                continue
            self._put(a, at)
            q = self._queue[a]
            if q:
                self._try_at(a, max(self._busy[a], q[0][0]))

    def _try_at(self, a: int, at: float) -> None:
        self._seq += 1
        heapq.heappush(self._tries, (at, self._seq, a))
        self._trying[a] = True

    def _collisions(self, settled: list[Tx], near: np.ndarray) -> np.ndarray:
        """Per settled broadcast, the receivers it was lost to: those in range of (or being)
        the sender of another broadcast that overlapped it in time."""
        n = near.shape[0]
        if not settled:
            return np.zeros((0, n), dtype=np.bool_)
        every = self._air
        s_all = np.array([tx.start for tx in every])
        e_all = np.array([tx.end for tx in every])
        who = np.array([tx.sender for tx in every], dtype=np.int64)
        s = np.array([tx.start for tx in settled])
        e = np.array([tx.end for tx in settled])
        mine = np.array([tx.sender for tx in settled], dtype=np.int64)
        overlap = (s_all[None, :] < e[:, None]) & (s[:, None] < e_all[None, :])
        overlap &= who[None, :] != mine[:, None]  # a radio's own broadcasts never overlap
        hits = overlap.astype(np.int32) @ near[:, who].T.astype(np.int32)
        return hits > 0
