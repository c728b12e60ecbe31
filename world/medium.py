"""The radio's medium beyond independent links: line of sight, path loss with shadowing, and
duplicates (``[links]``, each off by default). No I/O; used by :mod:`world.radio`.

* **Line of sight** (``line_of_sight``): the straight segment from the sender to the hearer,
  against the scenario's obstacle discs (:func:`fleet.core.geometry.segment_blockers`).
  ``"block"``: a message over a segment that crosses any of them is not received
  (``blocked_los``).
  ``"attenuate"``: it loses ``obstacle_loss_db`` per obstacle crossed, off the received power.
* **Path loss** (``pathloss = "log_distance"``): the received power, in dBm, is

      P = tx_power_dbm - ref_loss_db - 10 exponent log10(max(d, ref_distance) / ref_distance)
          - X - n_crossed obstacle_loss_db

  and the message is received when its SNR, ``P - noise_floor_dbm``, is at least
  ``snr_min_db`` (a hard threshold: with no shadowing, every link shorter than
  :func:`snr_range` carries everything and every longer one nothing). 2 R0 stays the hard
  limit of the range filter before all of this.
* **Shadowing** (``shadowing_db`` = sigma > 0): X is log-normal shadowing, normal in dB with
  mean 0 and standard deviation sigma, one value per pair of agents (both directions of a link
  see the same obstacles), correlated over movement as Gudmundson's model has it: when the
  two agents have moved ``m`` (the sum of their displacements) since the pair's last value,
  ``X' = rho X + sqrt(1 - rho^2) sigma Z`` with ``rho = exp(-m / shadowing_distance)`` and Z
  standard normal. X is updated at most once a step, when the first of the pair's links
  carries a message. Each pair draws from a stream of its own (seeded from ``[run] seed`` and
  the two ids), so shadowing never moves a link's own draws.
* **Duplicates** (``duplicate`` = p): a position that is delivered arrives a second time with
  probability p, the copy with its own delay (``latency`` plus its own exponential jitter),
  as netem's duplicate does; the receiver keeps the newest by send time, so a copy never
  changes what an agent uses, but it is on the wire (the agent counts it in ``received``).
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass

from fleet.core.config import LinksConfig
from fleet.core.geometry import Disc, segment_blockers


def pair_stream(seed: int, a: int, b: int) -> random.Random:
    """The shadowing stream of the pair {a, b} (the same for both directions)."""
    lo, hi = (a, b) if a <= b else (b, a)
    return random.Random(f"fleet/shadow/{seed}/{lo}/{hi}")


def std_normal(rng: random.Random) -> float:
    """One standard normal draw, by Box-Muller from two uniforms (no cached second value)."""
    u1, u2 = rng.random(), rng.random()
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)


@dataclass
class _Shade:
    """One pair's shadowing: its value (dB), the step it was last updated at, and where the
    two agents were then (in the pair's id order)."""

    rng: random.Random
    x_db: float = 0.0
    k: int = -1
    ax: float = 0.0
    ay: float = 0.0
    bx: float = 0.0
    by: float = 0.0


class Shadowing:
    """Gudmundson-correlated log-normal shadowing, one value per pair of agents."""

    def __init__(self, seed: int, sigma_db: float, distance: float) -> None:
        self.seed = seed
        self.sigma = sigma_db
        self.distance = distance
        self._pairs: dict[tuple[int, int], _Shade] = {}

    def value(self, a: int, pa: Sequence[float], b: int, pb: Sequence[float], k: int) -> float:
        """The pair {a, b}'s shadowing at step k, agents at ``pa`` and ``pb`` (dB)."""
        if self.sigma <= 0.0:
            return 0.0
        if a > b:
            a, pa, b, pb = b, pb, a, pa
        sh = self._pairs.get((a, b))
        if sh is None:
            sh = self._pairs[a, b] = _Shade(pair_stream(self.seed, a, b))
            sh.x_db = self.sigma * std_normal(sh.rng)
        elif sh.k != k:
            moved = math.hypot(pa[0] - sh.ax, pa[1] - sh.ay) + math.hypot(
                pb[0] - sh.bx, pb[1] - sh.by
            )
            rho = math.exp(-moved / self.distance)
            sh.x_db = rho * sh.x_db + math.sqrt(1.0 - rho * rho) * self.sigma * std_normal(sh.rng)
        else:
            return sh.x_db
        sh.k, sh.ax, sh.ay, sh.bx, sh.by = k, pa[0], pa[1], pb[0], pb[1]
        return sh.x_db


def received_dbm(d: float, links: LinksConfig, shadow_db: float, crossed: int) -> float:
    """The received power of a message over distance ``d`` (dBm), as the docstring's P."""
    ratio = max(d, links.ref_distance) / links.ref_distance
    return float(
        links.tx_power_dbm
        - links.ref_loss_db
        - 10.0 * links.exponent * math.log10(ratio)
        - shadow_db
        - crossed * links.obstacle_loss_db
    )


def snr_range(links: LinksConfig) -> float:
    """The distance at which the SNR is exactly ``snr_min_db`` with no shadowing and no
    obstacle: the path loss's own range (longer than 2 R0: the range filter decides)."""
    budget = links.tx_power_dbm - links.ref_loss_db - links.noise_floor_dbm - links.snr_min_db
    return float(links.ref_distance * 10.0 ** (budget / (10.0 * links.exponent)))


#: what the medium did to one message: ``(cause, snr_db, obstacle)``; cause "" (received),
#: "los" (line of sight blocked by ``obstacle``, its index) or "snr" (below snr_min_db); the
#: SNR None without path loss
Verdict = tuple[str, float | None, int | None]
RECEIVED: Verdict = ("", None, None)


class Medium:
    """Line of sight and path loss for one scenario's radio (duplicates are the radio's)."""

    def __init__(self, links: LinksConfig, obstacles: Sequence[Disc], seed: int) -> None:
        self.links = links
        self.obstacles = list(obstacles)
        self.los = links.line_of_sight if obstacles else "off"
        self.pathloss = links.pathloss == "log_distance"
        self.shadowing = Shadowing(seed, links.shadowing_db, links.shadowing_distance)
        self.on = self.los != "off" or self.pathloss
        # the SNR's constant part, its slope in log10(d / ref_distance), and the rest
        self.budget = float(links.tx_power_dbm - links.ref_loss_db - links.noise_floor_dbm)
        self.slope = 10.0 * float(links.exponent)
        self.d0 = float(links.ref_distance)
        self.snr_min = float(links.snr_min_db)
        self.ob_loss = float(links.obstacle_loss_db)

    def judge(self, i: int, pi: Sequence[float], j: int, pj: Sequence[float], k: int) -> Verdict:
        """The fate of j's message to i at step k, i at ``pi`` and j at ``pj``: the SNR is
        :func:`received_dbm`'s over the noise floor (the same terms, summed in one place)."""
        crossed: list[int] = []
        if self.los != "off":
            crossed = segment_blockers(pj[0], pj[1], pi[0], pi[1], self.obstacles)
            if crossed and self.los == "block":
                return ("los", None, crossed[0])
        if not self.pathloss:
            return RECEIVED
        d = math.hypot(pi[0] - pj[0], pi[1] - pj[1])
        d0 = self.d0
        snr = self.budget - (self.slope * math.log10(d / d0) if d > d0 else 0.0)
        snr -= self.shadowing.value(i, pi, j, pj, k)
        if crossed:
            snr -= len(crossed) * self.ob_loss
        if snr < self.snr_min:
            return ("snr", snr, crossed[0] if crossed else None)
        return ("", snr, None)
