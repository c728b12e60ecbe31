"""A spatial grid (a cell list) over the agents' positions: the pairs closer than a distance,
and each agent's least c over every other agent, in O(N x neighbours) expected, not O(N^2).

Pure numpy. The cell is the largest interaction distance ``h``: two points closer than ``h``
are in the same cell or in two cells that touch, so the pairs of each cell and of the cells
around it (:meth:`Grid.pairs`) hold every pair closer than ``h`` (and some farther apart,
which the caller's exact test drops). Every value is computed from the positions with the
same float operations as the scalar monitor (``dx * dx + dy * dy - d * d``), so the grid
changes which pairs are looked at, never a value.

A point that is not finite is in no cell; :func:`least_c` pairs it with every other point.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
#: cell coordinates are clipped to this (cells that far out are merged: more candidates only)
_CLIP = float(2**40)
#: the half of the 3 x 3 neighbourhood that visits each pair of cells once
_HALF = ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1))
_FULL = tuple((dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1))


def _expand(lo: I64, hi: I64) -> tuple[I64, I64]:
    """For ranges ``[lo[n], hi[n])``: the range index of every element, and the element."""
    counts = np.maximum(hi - lo, 0)
    total = int(counts.sum())
    if total == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    which = np.repeat(np.arange(lo.shape[0], dtype=np.int64), counts)
    starts = np.cumsum(counts) - counts
    pos = np.arange(total, dtype=np.int64) - np.repeat(starts, counts) + np.repeat(lo, counts)
    return which, pos


class Grid:
    """The finite points of ``x``, ``y`` in square cells of side ``h``.

    The cells are a dense table (with a border of empty cells) while the points' bounding box
    spans at most ``8 N + 64`` cells, as a fleet in its disc does; a sparser set is looked up by
    binary search."""

    def __init__(self, x: F64, y: F64, h: float) -> None:
        if not h > 0.0 or not math.isfinite(h):
            raise ValueError(f"grid cell {h!r}: must be finite and > 0")
        self.h = h
        finite = np.isfinite(x) & np.isfinite(y)
        self.members = np.flatnonzero(finite).astype(np.int64)
        cx = np.floor(np.clip(x[finite] / h, -_CLIP, _CLIP)).astype(np.int64)
        cy = np.floor(np.clip(y[finite] / h, -_CLIP, _CLIP)).astype(np.int64)
        n = cx.shape[0]
        self._x0 = int(cx.min()) - 1 if n else 0
        self._y0 = int(cy.min()) - 1 if n else 0
        self._wx = int(cx.max()) - self._x0 + 2 if n else 1
        self._wy = int(cy.max()) - self._y0 + 2 if n else 1
        self._dense = self._wx * self._wy <= 8 * n + 64
        if self._dense:
            key = (cx - self._x0) * self._wy + (cy - self._y0)
        else:
            self._ux = np.unique(cx)
            self._uy = np.unique(cy)
            key = np.searchsorted(self._ux, cx) * len(self._uy) + np.searchsorted(self._uy, cy)
        order = np.argsort(key, kind="stable")
        self.sorted = self.members[order]  # point indices, cell by cell
        skey = key[order]
        self._cx = cx[order]
        self._cy = cy[order]
        if self._dense:
            cells = self._wx * self._wy
            self._count = np.bincount(skey, minlength=cells).astype(np.int64)
            self._start = np.cumsum(self._count) - self._count
        else:
            self._cells, self._start, self._count = np.unique(
                skey, return_index=True, return_counts=True
            )

    def _lookup(self, cx: I64, cy: I64) -> tuple[I64, I64]:
        """The range ``[lo, hi)`` of the sorted points in each cell (empty for no cell)."""
        if self._dense:
            rx = cx - self._x0
            ry = cy - self._y0
            ok = (rx >= 0) & (rx < self._wx) & (ry >= 0) & (ry < self._wy)
            cell = np.where(ok, rx * self._wy + ry, 0)
        else:
            nx, ny = len(self._ux), len(self._uy)
            rx = np.minimum(np.searchsorted(self._ux, cx), nx - 1)
            ry = np.minimum(np.searchsorted(self._uy, cy), ny - 1)
            ok = (self._ux[rx] == cx) & (self._uy[ry] == cy)
            key = rx * ny + ry
            cell = np.minimum(np.searchsorted(self._cells, key), len(self._cells) - 1)
            ok &= self._cells[cell] == key
        lo = np.where(ok, self._start[cell], 0)
        hi = np.where(ok, lo + self._count[cell], 0)
        return lo, hi

    def pairs(self) -> tuple[I64, I64]:
        """Every pair (a, b), a < b, of points in the same or touching cells, once each."""
        out_a: list[I64] = []
        out_b: list[I64] = []
        n = self.sorted.shape[0]
        if n < 2:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        own = np.arange(n, dtype=np.int64)
        for dx, dy in _HALF:
            lo, hi = self._lookup(self._cx + dx, self._cy + dy)
            if dx == 0 and dy == 0:
                lo = own + 1  # the later points of its own cell
            which, pos = _expand(lo, hi)
            out_a.append(self.sorted[which])
            out_b.append(self.sorted[pos])
        a = np.concatenate(out_a)
        b = np.concatenate(out_b)
        return np.minimum(a, b), np.maximum(a, b)

    def around(self, qx: F64, qy: F64) -> tuple[I64, I64]:
        """Pairs (n, point) of the query point n at ``qx[n]``, ``qy[n]`` with every point in
        its cell and the 8 around it (the query itself included when it is one of them)."""
        cx = np.floor(np.clip(qx / self.h, -_CLIP, _CLIP)).astype(np.int64)
        cy = np.floor(np.clip(qy / self.h, -_CLIP, _CLIP)).astype(np.int64)
        out_q: list[I64] = []
        out_p: list[I64] = []
        for dx, dy in _FULL:
            lo, hi = self._lookup(cx + dx, cy + dy)
            which, pos = _expand(lo, hi)
            out_q.append(which)
            out_p.append(self.sorted[pos])
        return np.concatenate(out_q), np.concatenate(out_p)


def pair_c(x: F64, y: F64, r: F64, a: I64, b: I64) -> F64:
    """c_ab of eq. (2), d = r_a + r_b, for each pair: the monitor's floats."""
    with np.errstate(invalid="ignore", over="ignore"):
        dx = x[a] - x[b]
        dy = y[a] - y[b]
        d = r[a] + r[b]
        out: F64 = dx * dx + dy * dy - d * d
    return out


def close_pairs(x: F64, y: F64, r: F64, near: float) -> tuple[I64, I64, F64]:
    """Every pair (a < b) with c_ab < ``near`` or c_ab NaN, sorted by (a, b), and its c.

    ``near`` >= 0; a point that is not finite is paired with every other point (its c is
    then NaN or infinite, as the formula makes it)."""
    n = x.shape[0]
    empty_i = np.zeros(0, dtype=np.int64)
    if n < 2:
        return empty_i, empty_i, np.zeros(0)
    rmax = float(r.max())
    h = math.sqrt(4.0 * rmax * rmax + near) or 1.0
    grid = Grid(x, y, h)
    a, b = grid.pairs()
    bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
    if bad.shape[0]:
        others = np.arange(n, dtype=np.int64)
        ba = np.repeat(bad, n)
        bb = np.tile(others, bad.shape[0])
        keep = ba != bb
        ba, bb = np.minimum(ba[keep], bb[keep]), np.maximum(ba[keep], bb[keep])
        a = np.concatenate([a, ba])
        b = np.concatenate([b, bb])
        key = np.unique(a * n + b)
        a, b = key // n, key % n
    c = pair_c(x, y, r, a, b)
    keep = ~(c >= near)
    a, b, c = a[keep], b[keep], c[keep]
    order = np.lexsort((b, a))
    return a[order], b[order], c[order]


def least_c(x: F64, y: F64, r: F64, near: float, close: tuple[I64, I64, F64] | None = None) -> F64:
    """For each agent, its least c_ij over every other agent j (eq. 2, d = r_i + r_j): exact,
    NaN when one of them is NaN, +inf with no other agent.

    ``close``: :func:`close_pairs` of the same arguments, when the caller has it. An agent with
    a pair below ``near`` has its least among those; for the others the grid is searched with
    cells twice, four times, ... as large, until nothing outside the cells searched can be
    nearer (c >= h^2 - (r_i + r_max)^2 there)."""
    n = x.shape[0]
    out = np.full(n, math.inf)
    if n < 2:
        return out
    a, b, c = close if close is not None else close_pairs(x, y, r, near)
    with np.errstate(invalid="ignore"):
        np.minimum.at(out, a, c)
        np.minimum.at(out, b, c)
    rmax = float(r.max())
    h = math.sqrt(4.0 * rmax * rmax + near) or 1.0
    # an agent with no pair below ``near``: none of its pairs is NaN (those are in ``close``);
    # one that is not finite has every pair in ``close`` or infinite: settled too
    finite = np.isfinite(x) & np.isfinite(y)
    todo = np.flatnonzero((out >= near) & finite)
    span = 0.0
    if finite.any():
        span = max(float(np.ptp(x[finite])), float(np.ptp(y[finite])))
    while todo.shape[0]:
        h *= 2.0
        grid = Grid(x, y, h)
        q, p = grid.around(x[todo], y[todo])
        i = todo[q]
        keep = p != i
        q, i, p = q[keep], i[keep], p[keep]
        best = np.full(todo.shape[0], math.inf)
        np.minimum.at(best, q, pair_c(x, y, r, i, p))
        # a point outside the 3 x 3 cells searched is at least h away: c >= h^2 - (r_i + rmax)^2;
        # once h exceeds the points' span, every point is inside them
        bound = h * h - (r[todo] + rmax) ** 2
        done = (best <= bound) | (h > span)
        out[todo[done]] = best[done]
        todo = todo[~done]
    return out
