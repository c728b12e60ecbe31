"""``law = "safe"``: the paper's law with a certified last step. Pure math, no I/O.

The paper's law (:class:`agent.lbf.PaperLaw`) gives (u, omega). Three parts follow,
each switchable in ``[controller.safe]`` (:class:`fleet.core.config.SafeConfig`):

**Escape** (``escape``). A neighbour that the agent hears but that does not hear it back (the
leader, in the paper's pattern) does not avoid the agent, so the agent leaves when such a
neighbour is closing in faster than ``closing_speed``, would touch within ``escape_time`` at
that speed (and is within ``escape_zone`` of touching), and is on a straight course that passes
within ``escape_miss`` of touching the agent (its velocity estimated from its successive
positions). It heads away from it and sideways out of its path, at the full speed k once it
faces that way (u = k cos(theta - phi)), and keeps going for ``escape_hold`` seconds after the
threat has passed, to get clear rather than dither at its edge. When the way out is behind it,
it backs out (u < 0) while turning its tail to it, rather than drive at the threat while it
turns round. The way out is the direction nearest that ideal, at most 45 degrees off it, whose
first quarter metre is clear of everything else the agent avoids. A neighbour that is not
closing (a parked leader) is not fled: the clamp below treats it as a static obstacle, kept
``one_way_margin`` further off.

**Stall recovery** (``stall``). When the distance to the goal has not shrunk by
``stall_progress`` in ``stall_time`` seconds, away from the goal, the agent circulates around
the nearest disc it avoids (an obstacle or a neighbour) for ``circulate_time`` seconds, on the
side that faces its goal. This leaves the local minima of V that obstacles and parked agents
make.

**The clamp** (``clamp``), applied last, to every command: the largest speed u' <= u (omega
unchanged) that keeps, for every constraint c it covers, ``c_{k+1} >= (1 - gamma) c_k``. Over
one step of length T at constant (u, omega) the unicycle moves along the exact chord of its arc,

    Delta = u g,   g = L(omega) e(theta + omega T / 2),   L(omega) = 2 sin(omega T / 2) / omega,

which is linear in u for the fixed omega (computed as the world's integrator does,
world/kinematics.py). With ``c~`` the constraint for a disc grown by ``margin`` (so that
``c~ >= 0`` keeps c >= 2 d margin > 0, away from 0+), and r the agent's position:

* an obstacle, or a neighbour that does not hear back (taken as static): c~(r + u g) is the
  quadratic ``|g|^2 u^2 + 2 (r - p).g u + c~``, and ``c~_{k+1} >= (1 - gamma) c~_k`` is
  ``q(u) = |g|^2 u^2 + 2 (r - p).g u + gamma c~ >= 0``;
* the disc O (stay in): ``q(u) = -|g|^2 u^2 - 2 (r - p).g u + gamma c~ >= 0``;
* a reciprocal pair (each hears the other): both move, and
  ``c~_{k+1} = c~ + 2 r_ij.(Delta_i - Delta_j) + |Delta_i - Delta_j|^2 >= c~ + 2 r_ij.Delta_i
  + 2 r_ji.Delta_j``, so it suffices that each agent keeps its own linear share,
  ``2 r_ij.Delta_i >= -gamma c~ / 2``, which each computes from the same two positions.

Each q has q(0) = gamma c~ > 0, so the allowed speeds that start at 0 form an interval
[0, u_max] with u_max the smallest positive root (computed without cancellation); u' is the
least of u and every u_max. Since u = 0 always satisfies all of them, the clamp never fails,
and since Delta is the exact step, there is no discretisation error. ``c~_k >= 0`` then holds by
induction, and c_{k+1} - (1 - gamma) c_k = (c~_{k+1} - (1 - gamma) c~_k) + gamma (c - c~) >=
gamma (c - c~) > 0, a slack that covers rounding. From inside the margin (c~ <= 0) the clamp
keeps c from decreasing.

What this covers (docs/laws.md, "The safe law"): **proved**, in lockstep with fresh positions
(the agent's own pose exact, a neighbour's as of this step): obstacles, the disc O, and pairs
that hear each other. **Empirical**: a neighbour that does not hear back (escape, plus the
static treatment). **Impossible**: a pair where neither hears the other. Stale positions (a
lossy radio, realtime) are outside the proof; the record marks such violations ``stale``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

from agent.law import LawSpec, Neighbour
from agent.lbf import PaperLaw
from fleet.core.control import Command

#: status bits of the safe law (beside the paper law's 1-16 and CONTROLLER_ERROR's 64)
CLAMPED = 512  # the clamp lowered the speed
ESCAPING = 1024  # leaving a closing neighbour that does not hear back
CIRCULATING = 2048  # stall recovery: circulating around the nearest disc

_SMALL = 1e-4
#: the share of a root below which a speed is kept when c~ <= 0 (rounding)
_ROOT_SHRINK = 1.0 - 1e-9
#: an escape's way out must be clear for this far (m) ...
_LOOKAHEAD = 0.25
#: ... tried at these turns off the ideal direction, nearest first
_TURNS = tuple(
    sgn * k * math.pi / 8 for k in range(3) for sgn in ((1.0,) if k == 0 else (1.0, -1.0))
)
#: the offset (m) from a threat's course past which the side to leave to changes
_SIDE_HYSTERESIS = 0.05
#: an escape changes between forwards and backwards only past this heading error (rad)
_FLIP = 0.75 * math.pi


@dataclass(frozen=True)
class SafeOptions:
    """``[controller.safe]`` as the law reads it (defaults as in SafeConfig)."""

    clamp: bool = True
    gamma: float = 0.1
    margin: float = 0.01
    escape: bool = True
    escape_zone: float = 2.0
    escape_time: float = 1.5
    escape_hold: float = 0.5
    one_way_margin: float = 0.1
    closing_speed: float = 0.01
    escape_miss: float = 0.2
    stall: bool = True
    stall_time: float = 2.0
    stall_progress: float = 0.05
    circulate_time: float = 2.0

    @classmethod
    def of(cls, options: Mapping[str, bool | float]) -> SafeOptions:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown option(s) of law 'safe': {', '.join(unknown)}")
        return cls(**options)  # type: ignore[arg-type]


def chord(theta: float, omega: float, dt: float) -> tuple[float, float]:
    """g: the displacement of one step per unit speed, Delta = u g (world/kinematics.py)."""
    a = omega * dt
    if abs(a) < _SMALL:
        a2 = a * a
        s, c = 1.0 - a2 / 6.0, a * (0.5 - a2 / 24.0)
    else:
        h = math.sin(0.5 * a)
        s, c = math.sin(a) / a, 2.0 * h * h / a
    ct = math.cos(theta)
    st = math.sin(theta)
    return dt * (ct * s - st * c), dt * (st * s + ct * c)


def first_root(a: float, b: float, c: float) -> float:
    """The smallest u > 0 with a u^2 + b u + c = 0 for c > 0 (inf when there is none)."""
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return math.inf
    den = -b + math.sqrt(disc)
    if den <= 0.0:
        return math.inf
    return 2.0 * c / den


def static_limit(
    x: float,
    y: float,
    g: tuple[float, float],
    circle: tuple[float, float, float, float],
    gamma: float,
    margin: float,
) -> float:
    """The largest speed (inf: any) that keeps c~_{k+1} >= (1 - gamma) c~_k for one static
    circle (px, py, d, s): s = +1 stay out (an obstacle), s = -1 stay in (the disc O)."""
    px, py, d, s = circle
    rx = x - px
    ry = y - py
    gx, gy = g
    aa = gx * gx + gy * gy
    b = 2.0 * (rx * gx + ry * gy)
    if s > 0:
        dm = d + margin
        ct = rx * rx + ry * ry - dm * dm
        if ct > 0.0:
            return first_root(aa, b, gamma * ct)
        return math.inf if b >= 0.0 else 0.0
    dm = max(d - margin, 0.0)
    ct = dm * dm - (rx * rx + ry * ry)
    if ct > 0.0:
        return first_root(-aa, -b, gamma * ct)
    if b < 0.0:  # moving inwards: keep c from decreasing, -aa u^2 - b u >= 0
        return (-b / aa) * _ROOT_SHRINK if aa > 0.0 else math.inf
    return 0.0


def pair_limit(
    x: float,
    y: float,
    g: tuple[float, float],
    nx: float,
    ny: float,
    d: float,
    gamma: float,
    margin: float,
) -> float:
    """The largest speed that keeps this agent's share of a reciprocal pair's constraint:
    2 r_ij . Delta_i >= -gamma c~ / 2."""
    rx = x - nx
    ry = y - ny
    e = rx * g[0] + ry * g[1]
    if e >= 0.0:
        return math.inf
    dm = d + margin
    ct = rx * rx + ry * ry - dm * dm
    if ct <= 0.0:
        return 0.0
    return gamma * ct / (-4.0 * e)


def _slide(
    x: float, y: float, ex: float, ey: float, px: float, py: float, d: float, sgn: float
) -> tuple[float, float]:
    """(ex, ey) less its part into the circle (px, py, d, sgn) when the agent is within
    ``_LOOKAHEAD`` of its edge (sgn = +1: a disc to stay out of; -1: the disc O)."""
    rx = x - px
    ry = y - py
    dist = math.hypot(rx, ry)
    if dist <= 0.0 or abs(dist - d) > _LOOKAHEAD:
        return ex, ey
    nx = sgn * rx / dist  # the way out of the constraint's boundary
    ny = sgn * ry / dist
    into = ex * nx + ey * ny
    if into >= 0.0:
        return ex, ey
    sx = ex - into * nx
    sy = ey - into * ny
    return (sx, sy) if (sx != 0.0 or sy != 0.0) else (ex, ey)


def _wrap(a: float) -> float:
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w < 0.0:
        w += 2.0 * math.pi
    return w - math.pi


class SafeLaw:
    """The paper's law, then escape, stall recovery and the clamp (module docstring)."""

    #: the robots its clamp's proof covers: those that can slow at the same turn rate
    MODELS = ("unicycle", "diff_drive")

    def __init__(self, spec: LawSpec) -> None:
        self.opt = SafeOptions.of(spec.options)
        self.robot = spec.robot
        p = spec.params
        self.paper = PaperLaw(p)
        self.dt = spec.dt
        self.gx, self.gy = p.goal
        self.k = p.k
        self.lam = p.lam
        self.static = list(p.static)
        self.obstacles = [c for c in p.static if c[3] > 0]
        heard_by = set(spec.heard_by)
        #: neighbour id -> touching distance; reciprocal or not
        self.touch = {j: p.radius + p.neighbour_radius.get(j, p.radius) for j in spec.hears}
        self.mutual = {j: j in heard_by for j in spec.hears}
        # per one-way neighbour: (sample time, x, y, vx, vy); vx is nan until two samples
        self._track: dict[int, tuple[float, float, float, float, float]] = {}
        # stall recovery: (time, goal distance) of the last progress, and the circulation
        self._progress: tuple[float, float] | None = None
        self._circ_until = -math.inf
        self._circ_side = 1.0
        self._circ_about: tuple[float, float] | None = None
        #: while escaping: backing out (True) or driving forwards (False); None otherwise
        self._reverse: bool | None = None
        #: while escaping: the side of each threat's course the agent leaves to
        self._sides: dict[int, float] = {}
        #: the neighbours fled this step (the clamp leaves them to the escape)
        self._threats: list[int] = []
        #: the last escape: until when it holds, and its direction
        self._escape: tuple[float, tuple[float, float]] = (-math.inf, (0.0, 0.0))

    # -- the parts ---------------------------------------------------------------------------

    def _velocity(self, t: float, n: Neighbour) -> tuple[float, float] | None:
        ts = t - n.age
        prev = self._track.get(n.id)
        if prev is None:
            self._track[n.id] = (ts, n.x, n.y, math.nan, math.nan)
            return None
        pt, px, py, vx, vy = prev
        if ts > pt:
            vx = (n.x - px) / (ts - pt)
            vy = (n.y - py) / (ts - pt)
            self._track[n.id] = (ts, n.x, n.y, vx, vy)
        if math.isnan(vx):
            return None
        return vx, vy

    def _threat(
        self,
        t: float,
        x: float,
        y: float,
        one_way: Sequence[Neighbour],
        neighbours: Sequence[Neighbour],
    ) -> tuple[float, float] | None:
        """The escape direction from the closing one-way neighbours in the zone, or None."""
        ex = ey = 0.0
        found = False
        threats = self._threats
        threats.clear()
        for n in one_way:
            v = self._velocity(t, n)
            if v is None:
                continue
            rx, ry = x - n.x, y - n.y
            dist = math.hypot(rx, ry)
            if dist <= 0.0:
                continue
            ux, uy = rx / dist, ry / dist
            closing = v[0] * ux + v[1] * uy
            touch = self.touch[n.id]
            gap = dist - touch
            if (
                closing <= self.opt.closing_speed
                or gap > self.opt.escape_zone
                or gap > closing * self.opt.escape_time
            ):
                continue
            sp = math.hypot(v[0], v[1])
            vx, vy = v[0] / sp, v[1] / sp
            cross = vx * ry - vy * rx  # the agent's offset from the neighbour's course
            if abs(cross) > touch + self.opt.escape_miss:
                continue  # its course passes the agent by
            # away from it, and sideways out of its path: on the side the agent is on when
            # the escape starts, kept while it lasts (a head-on course would flip it)
            # the side of its course the agent leaves to, with hysteresis: on a head-on
            # course the sign of the offset flickers, and so would the way out
            side = self._sides.get(n.id, 0.0)
            if side * cross < -_SIDE_HYSTERESIS or side == 0.0:
                side = 1.0 if cross >= 0.0 else -1.0
            self._sides[n.id] = side
            threats.append(n.id)
            ex += ux - side * vy
            ey += uy + side * vx
            found = True
        if not found or (ex == 0.0 and ey == 0.0):
            return None
        return self._free_way(x, y, ex, ey, neighbours)

    def _free_way(
        self, x: float, y: float, ex: float, ey: float, neighbours: Sequence[Neighbour]
    ) -> tuple[float, float]:
        """The escape direction nearest (ex, ey), at most 90 degrees off it, whose first
        ``_LOOKAHEAD`` metres are clear of every disc the agent avoids and inside O; else
        (ex, ey) itself (the clamp then holds the agent)."""
        m = self.opt.margin
        # slide along what the agent is already up against: drop the part of the way out
        # that points into a disc (or out of O) within the lookahead
        for px, py, d, sgn in self.static:
            ex, ey = _slide(x, y, ex, ey, px, py, d, sgn)
        for n in neighbours:
            dn = self.touch.get(n.id)
            if dn is not None and n.id not in self._threats:
                ex, ey = _slide(x, y, ex, ey, n.x, n.y, dn, 1.0)
        base = math.atan2(ey, ex)
        for off in _TURNS:
            a = base + off
            qx = x + _LOOKAHEAD * math.cos(a)
            qy = y + _LOOKAHEAD * math.sin(a)
            clear = True
            for px, py, d, sgn in self.static:
                r2 = (qx - px) ** 2 + (qy - py) ** 2
                if (sgn > 0 and r2 < (d + m) ** 2) or (sgn < 0 and r2 > (d - m) ** 2):
                    clear = False
                    break
            if clear:
                for n in neighbours:
                    dn = self.touch.get(n.id)
                    if dn is not None and (qx - n.x) ** 2 + (qy - n.y) ** 2 < (dn + m) ** 2:
                        clear = False
                        break
            if clear:
                return math.cos(a), math.sin(a)
        return ex, ey

    def _stalled(self, t: float, e: float) -> bool:
        o = self.opt
        prog = self._progress
        if prog is None or e < prog[1] - o.stall_progress:
            self._progress = (t, e)
            return False
        return t - prog[0] >= o.stall_time and e > o.stall_progress

    def _circulate(
        self, x: float, y: float, discs: list[tuple[float, float, float]]
    ) -> tuple[float, float] | None:
        """The tangent direction around the nearest disc, on the side of the goal."""
        if self._circ_about is None:
            best = None
            for px, py, d in discs:
                gap = math.hypot(x - px, y - py) - d
                if best is None or gap < best[0]:
                    best = (gap, px, py)
            if best is None:
                return None
            self._circ_about = (best[1], best[2])
            nx, ny = x - best[1], y - best[2]
            # the tangent (-ny, nx) or its opposite, whichever faces the goal
            self._circ_side = 1.0 if (-ny) * (self.gx - x) + nx * (self.gy - y) >= 0.0 else -1.0
        px, py = self._circ_about
        nx, ny = x - px, y - py
        nn = math.hypot(nx, ny)
        if nn <= 0.0:
            return None
        nx, ny = nx / nn, ny / nn
        s = self._circ_side
        return -s * ny + 0.2 * nx, s * nx + 0.2 * ny

    # -- the law -----------------------------------------------------------------------------

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> Command:
        o = self.opt
        base = self.paper.step(t, x, y, theta, {n.id: (n.x, n.y) for n in neighbours})
        u, omega, v_big, phi, status = base
        one_way = [n for n in neighbours if not self.mutual.get(n.id, False)]
        e = math.hypot(x - self.gx, y - self.gy)
        heading: tuple[float, float] | None = None
        if o.escape and one_way:
            heading = self._threat(t, x, y, one_way, neighbours)
            if heading is not None:
                self._escape = (t + o.escape_hold, heading)
            elif t < self._escape[0]:
                heading = self._escape[1]  # get clear before turning back
            if heading is not None:
                u = self.k
                status |= ESCAPING
        if heading is None:
            self._reverse = None
            self._sides.clear()
            self._threats.clear()
        if o.stall:
            if heading is not None:
                self._progress = (t, e)  # fleeing is not a stall
            elif t < self._circ_until:
                discs = [(c[0], c[1], c[2]) for c in self.obstacles]
                discs += [(n.x, n.y, self.touch.get(n.id, 0.0)) for n in neighbours]
                heading = self._circulate(x, y, discs)
                if heading is not None:
                    status |= CIRCULATING
            elif self._stalled(t, e):
                self._circ_until = t + o.circulate_time
                self._circ_about = None
                self._progress = (self._circ_until, e)
                discs = [(c[0], c[1], c[2]) for c in self.obstacles]
                discs += [(n.x, n.y, self.touch.get(n.id, 0.0)) for n in neighbours]
                heading = self._circulate(x, y, discs)
                if heading is not None:
                    status |= CIRCULATING
        if heading is not None:
            phi = math.atan2(heading[1], heading[0])
            err = _wrap(theta - phi)
            if status & ESCAPING:
                # the way out behind the agent: back out along it, turning the tail to it,
                # rather than drive at the threat while it turns round; the choice holds for
                # the escape (flipping at 90 degrees would chatter) unless it turns badly wrong
                rev = self._reverse
                if rev is None or abs(_wrap(err - math.pi) if rev else err) > _FLIP:
                    rev = self._reverse = abs(err) > 0.5 * math.pi
                if rev:
                    err = _wrap(err - math.pi)
                    u = -self.k * math.cos(err)
                else:
                    u = self.k * math.cos(err)
            omega = -self.lam * err
        # what the robot can do (fleet/core/robots.py), before the clamp: the clamp then
        # checks the step the robot will take (a lower speed at the same omega keeps every
        # wheel within a limit it was within), and the world's saturation changes nothing
        u, omega = self.robot.actuate(u, omega)
        if o.clamp:
            if u >= 0.0:
                limit = self.limit(x, y, theta, omega, neighbours)
                if limit < u:
                    u = max(limit, 0.0)
                    status |= CLAMPED
            else:  # reversing: the same clamp on the reversed chord
                limit = self.limit(x, y, theta, omega, neighbours, reverse=True)
                if limit < -u:
                    u = -max(limit, 0.0)
                    status |= CLAMPED
        return Command(u, omega, v_big, phi, int(status))

    def limit(
        self,
        x: float,
        y: float,
        theta: float,
        omega: float,
        neighbours: Sequence[Neighbour],
        reverse: bool = False,
    ) -> float:
        """The clamp's largest speed for this (theta, omega): the least over the constraints
        (with ``reverse``, the largest |u| of a u < 0: Delta = |u| (-g))."""
        o = self.opt
        g = chord(theta, omega, self.dt)
        if reverse:
            g = (-g[0], -g[1])
        lim = math.inf
        for c in self.static:
            lim = min(lim, static_limit(x, y, g, c, o.gamma, o.margin))
        for n in neighbours:
            d = self.touch.get(n.id)
            if d is None or not (math.isfinite(n.x) and math.isfinite(n.y)):
                continue
            if self.mutual[n.id]:
                lim = min(lim, pair_limit(x, y, g, n.x, n.y, d, o.gamma, o.margin))
            elif n.id not in self._threats:  # a threat fled this step is the escape's
                # a one-way neighbour, as a static obstacle kept a little further off
                far = o.margin + o.one_way_margin
                lim = min(lim, static_limit(x, y, g, (n.x, n.y, d, 1.0), o.gamma, far))
        return lim
