"""The emulated radio: which positions reach whom, when, and which are lost. No I/O.

One :class:`Radio` serves ``fleet sim`` and the world process, so both deliver the same
messages at the same steps. Each step, every allowed link ``(i, j)`` (i may hear j) that is in
range (distance < 2 R0) and not cut by a fault carries one message: j's position at that step.

The link model (``[links]``, and per link ``[[links.overrides]]``), per message:

* **loss**: lost with probability ``loss``, independently;
* **bursts** (Gilbert-Elliott, the Gilbert variant: every message in the bad state is lost):
  the link's state moves before each message, good -> bad with probability
  ``p = burst_loss / (burst_length (1 - burst_loss))`` and bad -> good with probability
  ``r = 1 / burst_length``, so the long-run fraction lost in bursts is ``burst_loss`` and a
  burst lasts ``burst_length`` messages on average;
* **distance**: lost with probability ``edge_loss * s^2``, where
  ``s = clamp((d / (2 R0) - edge_start) / (1 - edge_start), 0, 1)``: nothing below
  ``edge_start`` of the range, rising quadratically to ``edge_loss`` at the edge;
* **delay**: ``latency + J``, J exponential with mean ``jitter``. A delay is a whole number of
  steps, the nearest (halves up): a message sent at step k with delay D arrives in the
  observation of step ``k + round(D / dt)``, so delays of less than half a step are none.
  Jitter can reorder messages; the receiver keeps the newest by send time. In a realtime run
  (``exact``) a delay is not rounded: the world publishes each message at its own wall-clock
  time, between its steps if need be.

A message survives only if no loss strikes it (the three are independent). Every link draws
its numbers from a stream of its own, seeded from ``[run] seed`` and the link's two ids, and
draws the same four numbers per message sent whatever the parameters: a run is reproducible,
and adding a link or changing another link's values does not change this link's fate.
Position noise (``[sensing] position_noise``) is drawn from the world's own stream, per message
sent, in link order.

Beyond the link model: the medium (:mod:`world.medium`: line of sight, path loss with
shadowing, duplicates), the air (:mod:`world.air`: with ``bitrate`` > 0 a link carries the
sender's broadcasts that end within the step, each of its own step's position, late by its
queue and air time, and lost where it collided; ``ber``: corrupted with the packet error
rate), and ``trace`` (each traced link takes, from each of its rows' time on, that row's
latency, jitter and loss).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from fleet.core.config import TRACE_COLUMNS, LinksConfig, Scenario
from fleet.core.faults import FaultSchedule
from fleet.core.wire import AIR_FATES, LinkCount, Nbr
from world.air import Air, broadcast_bits, packet_error_rate
from world.medium import Medium

#: a link's last message, the air's part in it (fleet.core.wire.AIR_FATES)
COLLIDED, CORRUPTED, QUEUED_DROP = (
    AIR_FATES.index(f) for f in ("collided", "corrupted", "queued_drop")
)
#: one delivery: (id heard, x, y, age at delivery in s)
Delivery = Nbr
_nbr = tuple.__new__


@dataclass(frozen=True)
class LinkParams:
    latency: float
    jitter: float
    loss: float
    burst_loss: float
    burst_length: float
    edge_loss: float
    edge_start: float

    @property
    def p_bad(self) -> float:
        """Good -> bad per message."""
        if self.burst_loss <= 0.0:
            return 0.0
        return min(1.0, self.burst_loss / (self.burst_length * (1.0 - self.burst_loss)))

    @property
    def p_good(self) -> float:
        """Bad -> good per message."""
        return 1.0 / self.burst_length


def link_params(links: LinksConfig) -> dict[tuple[int, int], LinkParams]:
    """Each overridden link's parameters (the others take ``[links]``'s)."""
    names = ("latency", "jitter", "loss", "burst_loss", "burst_length", "edge_loss", "edge_start")
    base = {n: getattr(links, n) for n in names}
    out: dict[tuple[int, int], LinkParams] = {}
    for ov in links.overrides:
        vals = dict(base)
        for n in names:
            v = getattr(ov, n)
            if v is not None:
                vals[n] = v
        out[(ov.link[0], ov.link[1])] = LinkParams(**vals)
    return out


def default_params(links: LinksConfig) -> LinkParams:
    return LinkParams(
        links.latency,
        links.jitter,
        links.loss,
        links.burst_loss,
        links.burst_length,
        links.edge_loss,
        links.edge_start,
    )


def trace_points(
    links: LinksConfig, by_pair: dict[tuple[int, int], tuple[int, LinkParams]]
) -> dict[int, list[tuple[float, LinkParams]]]:
    """[links] trace as each traced link's change points, in time order (rows at one time:
    the last wins): from each row's t on, the link's model values with the row's own.
    ``by_pair``: each link's index and its model's values, by (i, j)."""
    out: dict[int, list[tuple[float, LinkParams]]] = {}
    rows = sorted(enumerate(links.trace), key=lambda r: (r[1].t, r[0]))
    for _, row in rows:
        n, model = by_pair[(row.link[0], row.link[1])]
        given = {c: getattr(row, c) for c in TRACE_COLUMNS if getattr(row, c) is not None}
        out.setdefault(n, []).append((row.t, dataclasses.replace(model, **given)))
    return out


def trace_due(t: float, t_row: float) -> bool:
    """Does a trace row of time ``t_row`` hold at sim time ``t`` (a step's time, to 1 ns)?"""
    return t_row <= t + 1e-9


def link_stream(seed: int, i: int, j: int) -> random.Random:
    """Link (i, j)'s own random stream: the same in every process and on every machine
    (a string seed is hashed with SHA-512, not Python's salted hash)."""
    return random.Random(f"fleet/link/{seed}/{i}/{j}")


@dataclass
class LinkCounts:
    """One link's messages so far."""

    sent: int = 0
    delivered: int = 0
    lost: int = 0
    blocked: int = 0  # not sent: a fault (blackout, partition, a killed or frozen agent)
    #: the medium (world/medium.py): sent, but an obstacle stood in the line of sight
    blocked_los: int = 0
    #: second copies delivered ([links] duplicate)
    duplicated: int = 0
    #: the SNRs of the messages sent (path loss on): their sum (dB) and number
    snr_sum: float = 0.0
    snr_n: int = 0
    #: the air (world/air.py): lost in a collision; corrupted by bit errors; dropped from
    #: the sender's full queue
    collided: int = 0
    corrupted: int = 0
    queued_drop: int = 0
    #: the medium on: the delays of the messages delivered (s), their sum and number
    delay_sum: float = 0.0
    delay_n: int = 0

    @property
    def mean_snr_db(self) -> float | None:
        return self.snr_sum / self.snr_n if self.snr_n else None

    @property
    def mean_delay(self) -> float | None:
        return self.delay_sum / self.delay_n if self.delay_n else None


def _delay(prm: LinkParams, u_jit: float) -> float:
    """A message's delay: latency + J, J exponential with mean jitter (from the draw u_jit)."""
    delay = prm.latency
    if prm.jitter > 0.0:
        delay += -prm.jitter * math.log(1.0 - u_jit)
    return delay


def link_count(c: LinkCounts) -> LinkCount:
    """A link's counts as the wire and the record carry them."""
    return LinkCount(
        c.sent,
        c.delivered,
        c.lost,
        c.blocked,
        c.blocked_los,
        c.duplicated,
        c.mean_snr_db,
        c.collided,
        c.corrupted,
        c.queued_drop,
        c.mean_delay,
    )


@dataclass
class _Link:
    n: int
    i: int
    j: int
    hearer: int  # index of i
    source: int  # index of j
    params: LinkParams
    rng: random.Random
    bad: bool = False
    counts: LinkCounts = field(default_factory=LinkCounts)


class Radio:
    """Send each step's messages and hand out those that arrive."""

    def __init__(
        self,
        sc: Scenario,
        pairs: Sequence[tuple[int, int]],
        faults: FaultSchedule,
        exact: bool = False,
    ) -> None:
        self.dt = sc.run.dt
        self.range = 2.0 * sc.region.R0
        self.faults = faults
        self.model = sc.links.active
        #: nothing between the range filter and the receiver: every message sent arrives now
        self.perfect = not self.model and not faults
        index = {a: n for n, a in enumerate(sc.ids)}
        base = default_params(sc.links)
        special = link_params(sc.links)
        seed = sc.run.seed
        self.links = [
            _Link(n, i, j, index[i], index[j], special.get((i, j), base), link_stream(seed, i, j))
            for n, (i, j) in enumerate(pairs)
        ]
        links = sc.links
        #: [links] trace: per traced link, its change points (t, params) in time order, and
        #: how many have been applied
        self._trace = trace_points(links, {(lk.i, lk.j): (lk.n, lk.params) for lk in self.links})
        self._traced = {n: 0 for n in self._trace}
        discs = [(o.center[0], o.center[1], o.radius) for o in sc.obstacles]
        medium = Medium(links, discs, seed) if links.medium else None
        #: line of sight and path loss (None: neither is on)
        self.medium = medium if medium is not None and medium.on else None
        self.duplicate = links.duplicate
        self.by_hearer: dict[int, list[_Link]] = {i: [] for i in sc.ids}
        #: by the sender's layout index
        self.by_source: list[list[_Link]] = [[] for _ in sc.ids]
        for lk in self.links:
            self.by_hearer[lk.i].append(lk)
            self.by_source[lk.source].append(lk)
        self._ids = list(sc.ids)
        #: the air (None: bitrate 0, broadcasts take no time), and bit errors: each sender's
        #: PER (world/air.py)
        self.air = Air(links, sc.ids, seed, self.dt, self.range) if links.air else None
        self.ber = links.ber
        self._per = [packet_error_rate(links.ber, broadcast_bits(links, i)) for i in sc.ids]
        #: the medium on: delivered messages' delays are kept (LinkCounts.mean_delay)
        self._timing = links.medium
        #: the air or bit errors on: per link, what became of its last message (an index in
        #: fleet.core.wire.AIR_FATES); None: neither is on
        self.air_fates: bytearray | None = (
            bytearray(len(self.links)) if links.air or links.ber > 0.0 else None
        )
        #: in flight: arrival step -> [(link index, x, y, step sent, a duplicate's copy)]; an
        #: index, not the link: a tuple of plain numbers is one the garbage collector stops
        #: tracking, and thousands in flight (N = 50 with latency) would otherwise make each
        #: collection walk them all (half the link model's cost per message)
        self._pending: dict[int, list[tuple[int, float, float, int, bool]]] = {}
        #: exact (realtime) delays: a message arrives at its own sim time, not a step's; in
        #: flight: heap of (due time, sequence, link index, x, y, step sent, a copy)
        self.exact = exact
        self._timed: list[tuple[float, int, int, float, float, int, bool]] = []
        self._seq = 0

    def counts(self) -> list[LinkCounts]:
        return [lk.counts for lk in self.links]

    def in_flight(self) -> int:
        return sum(len(v) for v in self._pending.values()) + len(self._timed)

    def _fate(self, lk: _Link, px: float, py: float, qx: float, qy: float) -> float:
        """-1 if this message is lost, else its delay in s. Four draws, always."""
        prm = lk.params
        rnd = lk.rng.random
        u_loss, u_state, u_edge, u_jit = rnd(), rnd(), rnd(), rnd()
        if lk.bad:
            lk.bad = u_state >= prm.p_good
        else:
            lk.bad = u_state < prm.p_bad
        lost = lk.bad or u_loss < prm.loss
        if prm.edge_loss > 0.0:
            d = math.hypot(px - qx, py - qy) / self.range
            s = (d - prm.edge_start) / (1.0 - prm.edge_start)
            s = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
            lost = lost or u_edge < prm.edge_loss * s * s
        if lost:
            return -1.0
        return _delay(prm, u_jit)

    def transmit(
        self,
        k: int,
        positions: Sequence[Sequence[float]],
        up: Sequence[bool],
        noise: Callable[[], tuple[float, float]] | None = None,
        off: set[int] | frozenset[int] = frozenset(),
    ) -> dict[int, list[Nbr]]:
        """Send step k's messages (``up``: each link in range) and return, per hearer, the
        positions that arrive at step k, each as ``Nbr(id, x, y, age)``. ``noise`` draws the
        position noise of one message; ``off`` are agents whose radio is off this step (their
        process is frozen or dead): they send nothing, and what arrives for them is dropped."""
        dt = self.dt
        out: dict[int, list[Nbr]] = {i: [] for i in self.by_hearer}
        if self._trace:
            self._replay(k * dt)
        if self.air is not None:
            self._transmit_air(k, positions, up, noise, off, out)
        else:
            self._transmit_links(k, positions, up, noise, off, out)
        links = self.links
        for n, x, y, ks, dup in self._pending.pop(k, ()):
            self._land(links[n], x, y, k * dt - ks * dt, off, out, dup)
        if self.exact:
            self._deliver(k * dt, k, off, out)
        return out

    def _replay(self, t: float) -> None:
        """[links] trace: each traced link takes the values of its last row at or before t."""
        for n, points in self._trace.items():
            done = self._traced[n]
            while done < len(points) and trace_due(t, points[done][0]):
                self.links[n].params = points[done][1]
                done += 1
            self._traced[n] = done

    def _transmit_links(
        self,
        k: int,
        positions: Sequence[Sequence[float]],
        up: Sequence[bool],
        noise: Callable[[], tuple[float, float]] | None,
        off: set[int] | frozenset[int],
        out: dict[int, list[Nbr]],
    ) -> None:
        """Every link in range carries the sender's position of step k now."""
        faults = self.faults
        for lk in self.links:
            if not up[lk.n]:
                continue
            if lk.i in off or lk.j in off or (faults and faults.cut(k, lk.i, lk.j) is not None):
                lk.counts.blocked += 1
                continue
            q = positions[lk.source]
            x, y = q[0], q[1]
            if noise is not None:
                nx, ny = noise()
                x, y = x + nx, y + ny
            if not self.model:  # faults only: every message sent arrives now
                lk.counts.sent += 1
                self._land(lk, x, y, 0.0, off, out, False)
                continue
            self._send(lk, k, x, y, positions[lk.hearer], q, 0.0, False, off, out)

    def _transmit_air(
        self,
        k: int,
        positions: Sequence[Sequence[float]],
        up: Sequence[bool],
        noise: Callable[[], tuple[float, float]] | None,
        off: set[int] | frozenset[int],
        out: dict[int, list[Nbr]],
    ) -> None:
        """The air (world/air.py): each link in range carries the sender's broadcasts that
        end within step k, each with the position of its own step."""
        assert self.air is not None
        faults = self.faults
        live = [i not in off for i in self._ids]
        settled, hit, dropped = self.air.step(k, positions, live)
        carries = [False] * len(self.links)
        for lk in self.links:
            if not up[lk.n]:
                continue
            if lk.i in off or lk.j in off or (faults and faults.cut(k, lk.i, lk.j) is not None):
                lk.counts.blocked += 1
            else:
                carries[lk.n] = True
        fates = self.air_fates
        assert fates is not None
        for a in dropped:
            for lk in self.by_source[a]:
                if carries[lk.n]:
                    lk.counts.queued_drop += 1
                    fates[lk.n] = QUEUED_DROP
        dt = self.dt
        for m, tx in enumerate(settled):
            lost_to = None if hit is None else hit[m]
            waited = tx.end - tx.step * dt
            for lk in self.by_source[tx.sender]:
                if not carries[lk.n]:
                    continue
                x, y = tx.x, tx.y
                if noise is not None:
                    nx, ny = noise()
                    x, y = x + nx, y + ny
                collided = lost_to is not None and bool(lost_to[lk.hearer])
                q = positions[lk.source]
                self._send(lk, tx.step, x, y, positions[lk.hearer], q, waited, collided, off, out)

    def _send(
        self,
        lk: _Link,
        k: int,
        x: float,
        y: float,
        p: Sequence[float],
        q: Sequence[float],
        waited: float,
        collided: bool,
        off: set[int] | frozenset[int],
        out: dict[int, list[Nbr]],
    ) -> None:
        """One message on link lk, of the sender's position (x, y) of step k, with the hearer
        at p and the sender at q now; ``waited``: s it spent in the queue and on the air;
        ``collided``: it was lost in a collision at the hearer. Every draw is made whatever
        becomes of it: the link model's four, a duplicate's two, bit errors' one."""
        lk.counts.sent += 1
        delay = self._fate(lk, p[0], p[1], q[0], q[1])
        copy = self._copy_delay(lk) if self.duplicate > 0.0 else -1.0
        u_ber = lk.rng.random() if self.ber > 0.0 else 1.0
        fates = self.air_fates
        if fates is not None:
            fates[lk.n] = 0
        if self.medium is not None and not self._through(lk, p, q, k):
            return
        c = lk.counts
        if collided:
            c.collided += 1
            if fates is not None:
                fates[lk.n] = COLLIDED
            return
        if u_ber < self._per[lk.source]:
            c.corrupted += 1
            if fates is not None:
                fates[lk.n] = CORRUPTED
            return
        if delay < 0.0:
            c.lost += 1
            return
        self._arrive(lk, x, y, k, delay + waited, off, out, False)
        if copy >= 0.0:
            self._arrive(lk, x, y, k, copy + waited, off, out, True)

    def _copy_delay(self, lk: _Link) -> float:
        """A duplicate's two draws, whatever becomes of the message: the delay of its copy
        (latency + its own jitter), or -1 when there is none."""
        u_dup, u_jit = lk.rng.random(), lk.rng.random()
        if u_dup >= self.duplicate:
            return -1.0
        return _delay(lk.params, u_jit)

    def _through(self, lk: _Link, p: Sequence[float], q: Sequence[float], k: int) -> bool:
        """Does the medium let j's message to i through (line of sight, SNR)? Counts it."""
        assert self.medium is not None
        cause, snr, _obstacle = self.medium.judge(lk.i, p, lk.j, q, k)
        c = lk.counts
        if snr is not None:
            c.snr_sum += snr
            c.snr_n += 1
        if not cause:
            return True
        if cause == "los":
            c.blocked_los += 1
        else:
            c.lost += 1
        return False

    def _arrive(
        self,
        lk: _Link,
        x: float,
        y: float,
        k: int,
        delay: float,
        off: set[int] | frozenset[int],
        out: dict[int, list[Nbr]],
        dup: bool,
    ) -> None:
        """A message (or a duplicate's copy) sent at step k that arrives ``delay`` s later."""
        if self.exact and self.model:
            self._seq += 1
            heapq.heappush(self._timed, (k * self.dt + delay, self._seq, lk.n, x, y, k, dup))
            return
        steps = math.floor(delay / self.dt + 0.5) if delay > 0.0 else 0
        if steps == 0:
            self._land(lk, x, y, 0.0, off, out, dup)
        else:
            self._pending.setdefault(k + steps, []).append((lk.n, x, y, k, dup))

    def _land(
        self,
        lk: _Link,
        x: float,
        y: float,
        age: float,
        off: set[int] | frozenset[int],
        out: dict[int, list[Nbr]],
        dup: bool,
    ) -> None:
        """A message reaches its hearer now: delivered, unless the hearer's radio is off."""
        if lk.i in off:
            if not dup:
                lk.counts.blocked += 1
            return
        if dup:
            lk.counts.duplicated += 1
        else:
            lk.counts.delivered += 1
            if self._timing:
                lk.counts.delay_sum += age
                lk.counts.delay_n += 1
        out.setdefault(lk.i, []).append(_nbr(Nbr, (lk.j, x, y, age)))

    def next_due(self) -> float | None:
        """Exact delays: the sim time the next message in flight arrives (None: none)."""
        return self._timed[0][0] if self._timed else None

    def deliver_until(
        self, now: float, k: int, off: set[int] | frozenset[int] = frozenset()
    ) -> dict[int, list[Nbr]]:
        """Exact delays: the messages due by sim time ``now``, between step k and the next;
        ages are relative to step k's time (the time of the observation they top up)."""
        out: dict[int, list[Nbr]] = {}
        self._deliver(now, k, off, out)
        return out

    def _deliver(
        self, now: float, k: int, off: set[int] | frozenset[int], out: dict[int, list[Nbr]]
    ) -> None:
        timed = self._timed
        t = k * self.dt
        links = self.links
        while timed and timed[0][0] <= now:
            _due, _seq, n, x, y, ks, dup = heapq.heappop(timed)
            self._land(links[n], x, y, t - ks * self.dt, off, out, dup)
