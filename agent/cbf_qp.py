"""``law = "cbf_qp"``: the standard CBF-QP safety filter, as Robotarium users run it.

A baseline next to the paper's law: a go-to-goal velocity, filtered each step by a quadratic
program over control barrier functions (CBFs) on single-integrator dynamics, mapped to the
unicycle by the near-identity diffeomorphism (Robotarium's unicycle barrier certificates,
decentralised). Pure math, no I/O; deterministic (the same inputs give the same floats).

**The point.** The agent steers the point ``p = r + l (cos θ, sin θ)`` a distance
``l = projection`` (:data:`PROJECTION`) ahead of its centre ``r``. A velocity ``v`` of ``p``
is exactly the unicycle command

    u = cos θ vx + sin θ vy,    omega = (-sin θ vx + cos θ vy) / l

**The nominal.** ``v_nom = k tanh(|e|) e / |e|`` with ``e = goal - r``: the speed of the
paper's law (10a), ``k`` the agent's max speed, aimed along the centre's error (so the centre,
not the point, ends on the goal: the point then stands ``l`` ahead of it).

**The barriers.** Each constraint the agent knows is one circle, as in :mod:`agent.lbf`,
``h = s (|p - c|^2 - D^2)`` with ``s = +1`` to stay out and ``s = -1`` to stay in, the
distance inflated by ``l`` so that ``h >= 0`` keeps the centre safe (``|r - p| = l``):

* a neighbour ``j`` heard: ``c`` its position, ``D = radius + radius_j + l``, ``s = +1`` (its
  heading is not on the radio: its own centre stands for its point);
* an obstacle: ``D = d + l`` (``d`` = own radius + obstacle radius), ``s = +1``;
* the disc O: ``D = d - l`` (``d = R0 - radius``), ``s = -1``.

With ``dh/dt = 2 s (p - c) . (v - w)``, ``w`` the circle's velocity, the constraint is
``-2 s (p - c) . v <= share * gain * h^3 - 2 s (p - c) . w`` (Robotarium's cubic class-K
function, :data:`GAIN`):

* a neighbour that hears this agent back (it is in ``spec.heard_by``) avoids it too: it takes
  half, ``share = 1/2``, and ``w = 0`` (Robotarium's decentralised certificate);
* one that does not moves on regardless: ``share = 1`` and ``w`` its velocity, estimated from
  its positions (and their ages) at least :data:`VELOCITY_WINDOW` apart; 0 until then;
* the static circles: ``share = 1``, ``w = 0``.

And the speed: ``|vx|, |vy| <= k`` (the box) and ``|u| <= k``.

**The QP.** ``min |v - v_nom|^2`` over those: when ``v_nom`` meets every constraint it is the
optimum and is returned as it is (status 0; ``|v_nom| <= k`` meets the speed rows); otherwise
the QP is solved in closed form (status :data:`CBF_ACTIVE`), on the rows the box does not
already imply: with two variables its optimum is ``v_nom``'s projection onto the polygon of
the rows, which lies on one edge or at one vertex. :func:`project` tries each row ``v_nom``
breaks (the projection onto its line: if that meets every row it is the optimum, as it is
nearest among the points of a half-plane holding the polygon), then each pair of rows (their
intersection, if ``v_nom`` minus it is a non-negative mix of the two rows' normals, the KKT
conditions, and it meets every row), in row order: the first found is the optimum, exact to
rounding, and the same floats every time (the fast engine's kernel computes it the same way).

**A point mass** (``model = "double_integrator"``, fleet/core/robots.py) has no heading to
steer: its centre is the point (``l = 0``, no inflation), and the filtered velocity ``v`` of
its centre becomes the acceleration that reaches it within a step, ``(v - v_now) / dt``,
within ``accel_max``; an infeasible QP brakes it. ``v_now`` is its velocity as it tracks it
from its last two positions and the acceleration it carried out between them (its last
command through its limits, as the world applies them): exact in ``fleet sim`` and lockstep.
Nothing proves the barrier through the acceleration limit (docs/laws.md).

**Failures.** An infeasible QP (``v = 0`` is feasible unless some ``h < 0`` or a deaf
neighbour approaches: no candidate meets every row) stops the agent for the step,
``u = omega = 0``, status :data:`CBF_INFEASIBLE`. A non-finite neighbour position is ignored (status
:data:`BAD_INPUT`); a non-finite own pose gives the stop with both bits. Never an exception,
never a NaN. ``V`` of the command is the distance to the goal, ``phi`` the heading of ``v``
(``theta`` when ``v = 0``). Neighbour ages only time the velocity estimates: a position is
used as it is, however old (it is a baseline).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from agent.law import LawSpec, Neighbour
from fleet.core.control import Command
from fleet.core.robots import DOUBLE_INTEGRATOR, ROBOT_MODELS, clip_norm, double_integrator

#: l, the distance (m) of the steered point ahead of the agent's centre (Robotarium's
#: default projection distance); every barrier distance is inflated by it
PROJECTION = 0.05
#: gamma of the cubic class-K function, ``dh/dt >= -gamma h^3`` (Robotarium's barrier gain)
GAIN = 100.0
#: s: a neighbour that does not hear this agent has its velocity estimated from positions at
#: least this far apart in time
VELOCITY_WINDOW = 0.1
#: up to this many rows (static circles and neighbours) the fast path's check is scalar math;
#: beyond, numpy (the same arithmetic: the same decision)
SCALAR_ROWS = 64

#: status bit: a non-finite position (a neighbour's, ignored; or the agent's own) was given,
#: as :data:`agent.lbf.Status.BAD_INPUT`
BAD_INPUT = 16
#: status bit: the nominal velocity broke a constraint, the QP's solution was applied
CBF_ACTIVE = 128
#: status bit: the QP was infeasible or the solver failed: the agent stops for this step
CBF_INFEASIBLE = 256

#: a row counts as met within this share of its scale (|b| + |ax vx| + |ay vy| + 1), and a
#: vertex's two KKT multipliers as non-negative down to minus this share of their sum
FEAS_TOL = 1e-9


def _meets(
    ax: Sequence[float], ay: Sequence[float], b: Sequence[float], x: float, y: float
) -> bool:
    """Is (x, y) finite and does it meet every row ``ax x + ay y <= b`` (within
    :data:`FEAS_TOL`)?"""
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    for m in range(len(b)):
        px = ax[m] * x
        py = ay[m] * y
        if px + py - b[m] > FEAS_TOL * (1.0 + abs(b[m]) + abs(px) + abs(py)):
            return False
    return True


def project(
    ax: Sequence[float], ay: Sequence[float], b: Sequence[float], nx: float, ny: float
) -> tuple[float, float] | None:
    """argmin |v - (nx, ny)|^2 subject to ``ax vx + ay vy <= b`` (every row), in closed form
    (the module's docstring); None when no point meets every row."""
    if _meets(ax, ay, b, nx, ny):
        return nx, ny
    rows = len(b)
    for i in range(rows):
        a2 = ax[i] * ax[i] + ay[i] * ay[i]
        px = ax[i] * nx
        py = ay[i] * ny
        over = px + py - b[i]
        if a2 > 0.0 and over > FEAS_TOL * (1.0 + abs(b[i]) + abs(px) + abs(py)):  # broken
            f = over / a2
            x = nx - f * ax[i]
            y = ny - f * ay[i]
            if _meets(ax, ay, b, x, y):
                return x, y
    for i in range(rows):
        for j in range(i + 1, rows):
            det = ax[i] * ay[j] - ay[i] * ax[j]
            if det == 0.0:
                continue
            x = (b[i] * ay[j] - b[j] * ay[i]) / det
            y = (ax[i] * b[j] - ax[j] * b[i]) / det
            rx = nx - x
            ry = ny - y
            li = (rx * ay[j] - ry * ax[j]) / det
            lj = (ax[i] * ry - ay[i] * rx) / det
            least = -FEAS_TOL * (abs(li) + abs(lj))
            if li < least or lj < least:
                continue
            if _meets(ax, ay, b, x, y):
                return x, y
    return None


class CbfQpLaw:
    """The CBF-QP baseline (see the module's docstring); ``projection`` and ``gain`` may be
    overridden by a subclass."""

    #: the robots it drives (its commands saturated by each robot's own limits)
    MODELS = ROBOT_MODELS

    projection: float = PROJECTION
    gain: float = GAIN

    def __init__(self, spec: LawSpec) -> None:
        p = spec.params
        self.gx, self.gy = float(p.goal[0]), float(p.goal[1])
        self.k = float(p.k)
        self.l = float(self.projection)
        if not (self.l > 0.0 and math.isfinite(self.l)):
            raise ValueError(f"projection must be > 0 (got {self.l!r})")
        #: a point mass (double_integrator): no heading to steer, so its centre is the point
        #: (l = 0), and the filtered velocity becomes an acceleration (see _accelerate)
        self.robot = spec.robot
        self.point = spec.robot.model == DOUBLE_INTEGRATOR
        if self.point:
            self.l = 0.0
        self.dt = float(spec.dt)
        #: the point mass's own state as it tracks it: (t, x, y) last seen, its velocity, and
        #: the acceleration it last commanded
        self._seen: tuple[float, float, float] | None = None
        self._v = (0.0, 0.0)
        self._a = (0.0, 0.0)
        self.radius = float(p.radius)
        self.radii = {int(j): float(r) for j, r in p.neighbour_radius.items()}
        self.reciprocal = frozenset(spec.heard_by)
        cx: list[float] = []
        cy: list[float] = []
        dd: list[float] = []
        sg: list[float] = []
        for px, py, d, s in p.static:
            big = float(d) + self.l if s > 0 else max(float(d) - self.l, 0.0)
            cx.append(float(px))
            cy.append(float(py))
            dd.append(big * big)
            sg.append(1.0 if s > 0 else -1.0)
        self._scx = np.array(cx, dtype=np.float64)
        self._scy = np.array(cy, dtype=np.float64)
        self._sdd = np.array(dd, dtype=np.float64)
        self._ssg = np.array(sg, dtype=np.float64)
        self._sshare = np.ones(len(cx), dtype=np.float64)
        self._srows = list(zip(cx, cy, dd, sg, strict=True))
        # the neighbours' rows (D^2, share) for the last set of ids heard, and the indices
        # (in that order) of those that do not hear this agent back
        self._ids: tuple[int, ...] | None = None
        self._ndd: list[float] = []
        self._nshare: list[float] = []
        self._deaf: list[int] = []
        # their velocity estimates: id -> [x, y, t of the reference sample, vx, vy]
        self._track: dict[int, list[float]] = {}
        self._neighbour_rows(())

    def _neighbour_rows(self, ids: tuple[int, ...]) -> None:
        if ids == self._ids:
            return
        radius, radii, l, back = self.radius, self.radii, self.l, self.reciprocal
        self._ndd = [(radius + radii.get(j, radius) + l) ** 2 for j in ids]
        self._nshare = [0.5 if j in back else 1.0 for j in ids]
        self._deaf = [m for m, j in enumerate(ids) if j not in back]
        self._ids = ids
        # every row's D^2, -2 s and share * gain, the static circles' first, as arrays
        n = len(ids)
        self._dd = np.concatenate((self._sdd, self._ndd))
        self._m2sg = np.concatenate((-2.0 * self._ssg, np.full(n, -2.0)))
        self._sg = np.concatenate((self._ssg, np.ones(n)))
        self._sharegain = np.concatenate((self._sshare, self._nshare)) * self.gain

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> Command:
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            return Command(0.0, 0.0, 0.0, 0.0, BAD_INPUT | CBF_INFEASIBLE)
        if self.point:
            self._observe(t, x, y)
        status = 0
        k = self.k
        l = self.l
        c = math.cos(theta)
        s = math.sin(theta)
        px = x + l * c
        py = y + l * s
        ex = self.gx - x
        ey = self.gy - y
        dist = math.hypot(ex, ey)
        if dist > 0.0:
            speed = k * math.tanh(dist) / dist
            vx = speed * ex
            vy = speed * ey
        else:
            vx = vy = 0.0

        xs: Sequence[float] = ()
        ys: Sequence[float] = ()
        w: list[float] | None = None  # per neighbour, the velocity term of its row's b
        if neighbours:
            ids, xs, ys, ages = zip(*neighbours, strict=True)
            if not math.isfinite(sum(xs) + sum(ys)):
                good = [m for m in range(len(xs)) if math.isfinite(xs[m]) and math.isfinite(ys[m])]
                if len(good) < len(xs):
                    status |= BAD_INPUT
                ids, xs, ys, ages = (tuple(v[m] for m in good) for v in (ids, xs, ys, ages))
            self._neighbour_rows(ids)
            if self._deaf:
                # a neighbour that does not hear this agent moves on regardless: its estimated
                # velocity w enters dh/dt = 2 (p - c) . (v - w), so b gets -2 (p - c) . w
                w = [0.0] * len(xs)
                for m in self._deaf:
                    wx, wy = self._velocity(ids[m], xs[m], ys[m], t - ages[m])
                    if wx != 0.0 or wy != 0.0:
                        w[m] = -2.0 * ((px - xs[m]) * wx + (py - ys[m]) * wy)

        # the fast path: the nominal meets every constraint, so it is the QP's optimum
        if len(xs) + len(self._srows) <= SCALAR_ROWS:
            met = self._nominal_met(px, py, vx, vy, xs, ys, w)
        else:
            ax, ay, b = self._rows(px, py, xs, ys, w)
            met = bool(np.all(ax * vx + ay * vy <= b))
        if not met:
            if len(xs) + len(self._srows) <= SCALAR_ROWS:
                ax, ay, b = self._rows(px, py, xs, ys, w)
            sol = self._solve(ax, ay, b, vx, vy, c, s)
            if sol is None:
                if self.point:  # a point mass stops by braking
                    return self._accelerate(0.0, 0.0, dist, theta, status | CBF_INFEASIBLE)
                return Command(0.0, 0.0, dist, theta, status | CBF_INFEASIBLE)
            vx, vy = sol
            status |= CBF_ACTIVE
        if self.point:
            phi = math.atan2(vy, vx) if (vx != 0.0 or vy != 0.0) else theta
            return self._accelerate(vx, vy, dist, phi, status)

        u = min(max(c * vx + s * vy, -k), k)  # only the solver's tolerance can pass k
        omega = (c * vy - s * vx) / l
        phi = math.atan2(vy, vx) if (vx != 0.0 or vy != 0.0) else theta
        return Command(u, omega, dist, phi, status)

    def _observe(self, t: float, x: float, y: float) -> None:
        """A point mass's velocity, from its last two positions and the acceleration it
        carried out between (its last command through its robot's limits, as the world
        applies them: exact over a step of constant acceleration, ``v' = dp / h + a h / 2``).
        It starts at rest."""
        seen = self._seen
        self._seen = (t, x, y)
        if seen is None:
            return
        h = t - seen[0]
        if h <= 0.0:
            return
        r = self.robot
        vx, vy = self._v
        ax, ay = double_integrator(*self._a, vx, vy, r.accel_max, r.speed_max, h)
        self._v = ((x - seen[1]) / h + 0.5 * ax * h, (y - seen[2]) / h + 0.5 * ay * h)

    def _accelerate(self, vx: float, vy: float, dist: float, phi: float, status: int) -> Command:
        """The point mass's command: the acceleration that reaches the filtered velocity
        within one step (``(v - v_now) / dt``), at most ``accel_max`` (its direction kept)."""
        wx, wy = self._v
        dt = self.dt
        ax, ay = clip_norm((vx - wx) / dt, (vy - wy) / dt, self.robot.accel_max)
        self._a = (ax, ay)
        return Command(ax, ay, dist, phi, status)

    def _nominal_met(
        self,
        px: float,
        py: float,
        vx: float,
        vy: float,
        xs: Sequence[float],
        ys: Sequence[float],
        w: list[float] | None,
    ) -> bool:
        """Does ``(vx, vy)`` meet every row? Scalar math, for a few rows."""
        gain = self.gain
        for cx, cy, dd, sg in self._srows:  # sg * gain: share 1
            dx = px - cx
            dy = py - cy
            h = sg * (dx * dx + dy * dy - dd)
            m2sg = -2.0 * sg
            if m2sg * dx * vx + m2sg * dy * vy > gain * (h * h * h):
                return False
        for m, (cx, cy, dd, share) in enumerate(zip(xs, ys, self._ndd, self._nshare, strict=True)):
            dx = px - cx
            dy = py - cy
            h = dx * dx + dy * dy - dd
            b = share * gain * (h * h * h)  # s = +1: h, -2 s dx as below
            if w is not None:
                b += w[m]
            if -2.0 * dx * vx + -2.0 * dy * vy > b:
                return False
        return True

    def _rows(
        self,
        px: float,
        py: float,
        xs: Sequence[float],
        ys: Sequence[float],
        w: list[float] | None,
    ) -> tuple[Any, Any, Any]:
        """Every row ``ax vx + ay vy <= b``, the static circles' first, as arrays (the same
        arithmetic as :meth:`_nominal_met`'s)."""
        if not xs:
            self._neighbour_rows(())
        dx = px - np.concatenate((self._scx, xs))
        dy = py - np.concatenate((self._scy, ys))
        h = self._sg * (dx * dx + dy * dy - self._dd)
        ax = self._m2sg * dx
        ay = self._m2sg * dy
        b = self._sharegain * (h * h * h)
        if w is not None:
            b[len(self._srows) :] += w
        return ax, ay, b

    def _velocity(self, j: int, x: float, y: float, ts: float) -> tuple[float, float]:
        """Neighbour ``j``'s velocity, estimated from its positions (``ts``: when it was at
        ``(x, y)``): the displacement from a reference sample at least
        :data:`VELOCITY_WINDOW` s older, over the time between; 0 until there is one."""
        tr = self._track.get(j)
        if tr is None:
            self._track[j] = [x, y, ts, 0.0, 0.0]
            return 0.0, 0.0
        gap = ts - tr[2]
        if gap >= VELOCITY_WINDOW:
            tr[3] = (x - tr[0]) / gap
            tr[4] = (y - tr[1]) / gap
            tr[0], tr[1], tr[2] = x, y, ts
        return tr[3], tr[4]

    def _solve(
        self, ax: Any, ay: Any, b: Any, vx: float, vy: float, c: float, s: float
    ) -> tuple[float, float] | None:
        """argmin |v - v_nom|^2 s.t. ax vx + ay vy <= b, the box and |u| <= k (:func:`project`);
        None if no point meets them."""
        k = self.k
        # rows the box already implies (|ax| k + |ay| k <= b) cannot bind: leave them out
        rax: list[float] = []
        ray: list[float] = []
        rb: list[float] = []
        for xa, ya, bb in zip(ax.tolist(), ay.tolist(), b.tolist(), strict=True):
            if (abs(xa) + abs(ya)) * k > bb:
                rax.append(xa)
                ray.append(ya)
                rb.append(bb)
        # the box |vx|, |vy| <= k, and |u| = |c vx + s vy| <= k
        rax += [1.0, 0.0, -1.0, 0.0, c, -c]
        ray += [0.0, 1.0, 0.0, -1.0, s, -s]
        rb += [k] * 6
        if not all(math.isfinite(v) for v in (*rax, *ray, *rb)):
            return None  # positions so far out that the squares overflowed
        sol = project(rax, ray, rb, vx, vy)
        if sol is None:
            return None
        sx, sy = sol
        # rounding may leave it a hair outside the box
        return min(max(sx, -k), k), min(max(sy, -k), k)
