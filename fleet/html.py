"""``fleet html``: one self-contained HTML page that replays a record in any browser.

The page needs no network and no file beside it: the run's data is one JSON object in a
``<script type="application/json" id="fleet-data">`` element (:func:`page_data`), drawn by the
page's own script on canvases: the arena to scale (the disc O, the obstacles, each agent's disc
and heading, its trail and its whole path faintly, starts, goals, the links up), a
play/pause button, a time slider and a speed choice, the events marked on a timeline (a click
seeks), the events so far in a list, and a chart of the least collision constraint over time.
The script sets ``data-ready="1"`` on ``<body>`` once it has drawn its first frame (and
``data-error`` with the message should it fail), so that a headless browser can tell.

Size. A record of more than :data:`MAX_FRAMES` steps, or whose poses would take more than
:data:`MAX_VALUES` numbers, is shown at every s-th step (always with its last), read so from
the file (the other steps are never held); each frame's min c is the least over the steps since
the previous frame, so no dip is lost. The links are those allowed (up to
:data:`MAX_LINKS`; none above), up or down as the link_drop and link_restored events say.
Positions are rounded to 1e-4, headings to 1e-3, constraint values to 6 significant digits. At most
:data:`MAX_EVENTS` events are embedded (violations first). The paper run (1,619 steps) is about
0.2 MB.

``#t=12.5`` at the end of the page's address opens it at that time.
"""

from __future__ import annotations

import bisect
import html
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fleet.core.errors import BadInputError, RecordError
from fleet.core.robots import body_boxes
from fleet.core.wire import Event
from fleet.record.reader import RecordData, count_steps, read_record, stride

#: the most frames a page holds (a longer record is decimated)
MAX_FRAMES = 2000
#: the most pose numbers (x, y and heading of every agent in every frame) a page holds
MAX_VALUES = 1_500_000
#: the most events a page holds (violations are kept first)
MAX_EVENTS = 5000
#: an event's detail is cut to this many characters
MAX_DETAIL = 300
#: the most links a page draws (a fleet with more draws none: they would hide the robots)
MAX_LINKS = 2000
#: the version of the embedded data's layout
PAGE_FORMAT = 2
#: the id of the script element that holds the data
DATA_ID = "fleet-data"


def frame_budget(n_agents: int) -> int:
    """How many frames a page of ``n_agents`` agents may hold."""
    return max(2, min(MAX_FRAMES, MAX_VALUES // max(1, 3 * n_agents)))


def frame_rows(n: int, max_frames: int) -> list[int]:
    """Which of ``n`` steps (their rows) a page shows: all of them when they fit, else every
    s-th from the first, s = ceil((n - 1) / (max_frames - 1)), and the last one always."""
    if max_frames < 2:
        raise ValueError(f"max_frames must be at least 2, got {max_frames}")
    if n <= max_frames:
        return list(range(n))
    stride = math.ceil((n - 1) / (max_frames - 1))
    rows = list(range(0, n, stride))
    if rows[-1] != n - 1:
        rows.append(n - 1)
    return rows


def _num(v: float, digits: int) -> float | None:
    """A JSON number rounded to ``digits`` decimals, or None when it is not finite."""
    return round(v, digits) if math.isfinite(v) else None


def _sig(v: float | None) -> float | None:
    """A JSON number to 6 significant digits, or None when it is absent or not finite."""
    if v is None or not math.isfinite(v):
        return None
    return float(f"{v:.6g}")


def _window_min(lows_k: Any, per_step: Any, frame_k: Sequence[int]) -> list[float | None]:
    """For each frame, the least finite value of the steps since the previous frame (the
    first frame: itself), from every step's value (``lows_k`` their steps)."""
    out: list[float | None] = []
    ends = np.searchsorted(lows_k, np.asarray(frame_k), side="right").tolist()
    prev = 0
    for end in ends:
        part = per_step[prev:end]
        part = part[np.isfinite(part)]
        out.append(float(part.min()) if part.shape[0] else None)
        prev = end
    return out


def _view(rec: RecordData) -> tuple[list[float], bool]:
    """The arena's bounds ``[xmin, xmax, ymin, ymax]``, as ``fleet plot`` frames paths.png,
    and whether the disc O is in them: it is, unless it dwarfs everything in it (then the view
    frames the paths, starts, goals and obstacles, and the page says that O extends beyond)."""
    sc = rec.scenario
    xs: list[float] = []
    ys: list[float] = []
    for arr, out in ((rec.steps.x, xs), (rec.steps.y, ys)):
        fin = arr[np.isfinite(arr)]
        if fin.shape[0]:
            out += [float(fin.min()), float(fin.max())]
    for ag in sc.agents:
        for px, py in (ag.start, ag.goal):
            xs += [px - ag.radius, px + ag.radius]
            ys += [py - ag.radius, py + ag.radius]
    for ob in sc.obstacles:
        (ox, oy), r = ob.center, ob.radius
        xs += [ox - r, ox + r]
        ys += [oy - r, oy + r]
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-9)
    (cx, cy), r0 = sc.region.center, sc.region.R0
    in_view = not 2.0 * r0 > 3.0 * span
    if in_view:
        xs += [cx - r0, cx + r0]
        ys += [cy - r0, cy + r0]
        pad = 0.04 * max(max(xs) - min(xs), max(ys) - min(ys))
    else:
        pad = 0.15 * span
    return [min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad], in_view


def _events(events: Sequence[Event], frame_k: Sequence[int]) -> list[dict[str, Any]]:
    """The events a page lists, each with the frame that shows it (the first frame at or after
    its step), at most :data:`MAX_EVENTS` of them, violations first."""
    chosen = list(events)
    if len(chosen) > MAX_EVENTS:
        viol = [e for e in chosen if e.kind == "violation"][:MAX_EVENTS]
        rest = [e for e in chosen if e.kind != "violation"][: MAX_EVENTS - len(viol)]
        keep = {id(e) for e in viol + rest}
        chosen = [e for e in chosen if id(e) in keep]
    last = len(frame_k) - 1
    out = []
    for e in chosen:
        detail = e.detail if len(e.detail) <= MAX_DETAIL else e.detail[: MAX_DETAIL - 1] + "…"
        out.append(
            {
                "step": e.step,
                "t": _num(e.t, 6),
                "kind": e.kind,
                "agents": list(e.agents),
                "detail": detail,
                "frame": min(bisect.bisect_left(frame_k, e.step), last),
            }
        )
    return out


def link_states(
    links: Sequence[tuple[int, int]], events: Sequence[Event], ks: Sequence[int]
) -> list[list[bool]]:
    """For each step of ``ks`` (ascending), each link's state: up, or down as the link_drop
    and link_restored events say (every link is up before the first step)."""
    index = {pair: n for n, pair in enumerate(links)}
    state = [True] * len(links)
    flips = sorted(
        (e.step, n, e.kind == "link_restored")
        for e in events
        if e.kind in ("link_drop", "link_restored")
        and len(e.agents) == 2
        and (n := index.get((e.agents[0], e.agents[1]))) is not None
    )
    out: list[list[bool]] = []
    at = 0
    for k in ks:
        while at < len(flips) and flips[at][0] <= k:
            state[flips[at][1]] = flips[at][2]
            at += 1
        out.append(list(state))
    return out


def _link_changes(
    links: Sequence[tuple[int, int]], events: Sequence[Event], frame_k: Sequence[int]
) -> list[list[Any]]:
    """Per link, ``[up at the first frame (0/1), [frames at which it flips]]``."""
    states = link_states(links, events, frame_k)
    out: list[list[Any]] = []
    for n in range(len(links)):
        col = [row[n] for row in states]
        flips = [f for f in range(1, len(col)) if col[f] != col[f - 1]]
        out.append([int(col[0]) if col else 1, flips])
    return out


def few_links(sc: Any) -> bool:
    """Does a view draw the links: at most :data:`MAX_LINKS` of them allowed?"""
    n = len(sc.agents)
    return sum(n - 1 if a.hears == "all" else len(a.hears) for a in sc.agents) <= MAX_LINKS


def read_sampled(record_path: str | Path, n_agents: int | None = None) -> RecordData:
    """A record read for a view: every s-th step (and the last) for at most
    :func:`frame_budget` rows, the other steps never held."""
    steps = count_steps(record_path)
    if n_agents is None:
        n_agents = len(read_record(record_path, steps=False).scenario.agents)
    return read_record(record_path, every=stride(steps, frame_budget(n_agents)))


def page_data(rec: RecordData, max_frames: int | None = None) -> dict[str, Any]:
    """The JSON object a page embeds: the scenario's geometry, the shown frames' poses, the
    links' states, min c over time and the events. ``max_frames`` defaults to
    :func:`frame_budget`.

    Raises :class:`RecordError` when the record holds no step.
    """
    table = rec.steps
    if not len(table):
        where = repr(rec.path) if rec.path else "the record"
        raise RecordError(f"RUN: {where} holds no step to show")
    sc = rec.scenario
    n = len(sc.agents)
    rows = frame_rows(len(table), max_frames or frame_budget(n))
    pick = np.asarray(rows)
    frame_k = table.k[pick].tolist()
    lows = table.lows
    min_c = np.fmin(lows.agents, lows.obstacles)
    links = list(sc.hearing_pairs()) if few_links(sc) else []
    xs, ys, ths = table.x[pick], table.y[pick], table.theta[pick]
    summary = rec.summary
    view, in_view = _view(rec)
    return {
        "format": PAGE_FORMAT,
        "name": sc.run.name,
        "mode": rec.config.mode,
        "clock": rec.config.clock,
        "complete": rec.complete,
        "reason": summary.reason if summary is not None else "",
        "dt": sc.run.dt,
        "steps": int(lows.k.shape[0]),
        "stride": frame_k[1] - frame_k[0] if len(frame_k) > 1 else 1,
        "view": [_num(v, 4) for v in view],
        "region_in_view": in_view,
        "region": {"center": list(sc.region.center), "R0": sc.region.R0},
        "obstacles": [{"center": list(o.center), "radius": o.radius} for o in sc.obstacles],
        "agents": [
            {
                "id": a.id,
                "role": a.role,
                "radius": a.radius,
                "start": list(a.start),
                "goal": list(a.goal),
                # its body beside its disc, in its own frame: [cx, cy, length, width] boxes
                "body": [
                    [_num(v, 4) for v in box] for box in body_boxes(sc.robot_of(a.id), a.radius)
                ],
            }
            for a in sc.agents
        ],
        "links": [list(p) for p in links],
        "links_drawn": few_links(sc),
        "frames": {
            "k": frame_k,
            "t": [_num(v, 6) for v in table.t[pick].tolist()],
            "x": [[_num(v, 4) for v in col] for col in xs.T.tolist()],
            "y": [[_num(v, 4) for v in col] for col in ys.T.tolist()],
            "theta": [[_num(v, 3) for v in col] for col in ths.T.tolist()],
        },
        "link_changes": _link_changes(links, rec.events, frame_k),
        "min_c": [_sig(v) for v in _window_min(lows.k, min_c, frame_k)],
        "min_c_region": [_sig(v) for v in _window_min(lows.k, lows.region, frame_k)],
        "events": _events(rec.events, frame_k),
        "events_total": len(rec.events),
    }


_DATA_RE = re.compile(r'<script type="application/json" id="' + DATA_ID + r'">(.*?)</script>', re.S)


def embed_json(obj: Any) -> str:
    """JSON that is safe inside a ``<script>`` element: no ``<`` (so no ``</script>``), no
    NaN or infinity."""
    text = json.dumps(obj, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return text.replace("<", "\\u003c").replace("\u2028", "\\u2028").replace("\u2029", "\\u2029")


def extract_data(page: str) -> dict[str, Any]:
    """The data object a page embeds (the inverse of :func:`render_page`'s embedding)."""
    m = _DATA_RE.search(page)
    if m is None:
        raise BadInputError(f"no <script id={DATA_ID!r}> element in the page")
    obj: dict[str, Any] = json.loads(m.group(1))
    return obj


def render_page(data: dict[str, Any]) -> str:
    """The whole HTML page for ``data`` (:func:`page_data`)."""
    title = f"fleet: {data['name']} ({data['mode']})"
    return (
        _PAGE.replace("@@TITLE@@", html.escape(title))
        .replace("@@STYLE@@", _STYLE)
        .replace("@@SCRIPT@@", _SCRIPT)
        .replace("@@DATA@@", embed_json(data))
    )


def write_html(record_path: str | Path, out: str | Path | None = None) -> Path:
    """Read a record and write its page to ``out`` (default: the record's path with the
    suffix ``.html``). Returns the page's path.

    Raises :class:`RecordError` when the record is missing, not a fleet record or holds no
    step, and :class:`BadInputError` when ``out`` cannot be written.
    """
    target = Path(out) if out is not None else Path(record_path).with_suffix(".html")
    if target.is_dir():
        raise BadInputError(f"--out: {str(target)!r} is a directory, not a file")
    if target.exists() and target.resolve() == Path(record_path).resolve():
        raise BadInputError(f"--out: {str(target)!r} is the record itself")
    rec = read_sampled(record_path)
    text = render_page(page_data(rec))
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text, encoding="utf-8")
    except OSError as err:
        raise BadInputError(f"--out: cannot write {str(target)!r}: {err.strerror or err}") from None
    return target


_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>@@TITLE@@</title>
<style>@@STYLE@@</style>
</head>
<body>
<header><h1 id="title"></h1><div id="info"></div></header>
<main>
  <div id="arena-box"><canvas id="arena" aria-label="the arena"></canvas></div>
  <aside>
    <div id="legend"></div>
    <h2>Events so far</h2>
    <ol id="events"></ol>
  </aside>
</main>
<section id="controls">
  <button id="play" type="button" title="play / pause (space)">&#9654; play</button>
  <input id="slider" type="range" min="0" max="0" value="0" step="1" aria-label="time">
  <span id="clock"></span>
  <label>speed <select id="speed">
    <option value="0.25">0.25x</option><option value="0.5">0.5x</option>
    <option value="1" selected>1x</option><option value="2">2x</option>
    <option value="5">5x</option><option value="10">10x</option>
  </select></label>
</section>
<section id="charts">
  <canvas id="timeline" aria-label="events over time (click to seek)"></canvas>
  <canvas id="minc" aria-label="min c over time"></canvas>
</section>
<footer id="note"></footer>
<script type="application/json" id="fleet-data">@@DATA@@</script>
<script>@@SCRIPT@@</script>
</body>
</html>
"""

_STYLE = """
*{box-sizing:border-box}
body{margin:0;font:14px/1.35 system-ui,-apple-system,"Segoe UI",sans-serif;color:#222;
 background:#fafafa}
header{padding:8px 14px;border-bottom:1px solid #ddd;background:#fff}
h1{font-size:18px;margin:0 0 2px}
h2{font-size:14px;margin:10px 0 4px}
#info,#note{color:#555;font-size:12px}
main{display:flex;gap:10px;padding:10px 14px}
#arena-box{flex:1 1 auto;min-width:0;background:#fff;border:1px solid #ddd}
#arena{display:block;width:100%;height:62vh;min-height:320px}
aside{flex:0 0 270px;font-size:12px;max-height:62vh;overflow:auto}
#legend div{margin:2px 0;white-space:nowrap}
.sw{display:inline-block;width:12px;height:12px;border-radius:6px;vertical-align:-2px;
 margin-right:5px;border:1px solid #0004}
#events{padding-left:20px;margin:0}
#events li{margin:2px 0;cursor:pointer}
#events li:hover{text-decoration:underline}
.k-violation{color:#c00;font-weight:600}
.k-link_drop{color:#b60}
.k-goal_reached{color:#270}
#controls{display:flex;align-items:center;gap:10px;padding:4px 14px}
#slider{flex:1 1 auto}
#clock{font-variant-numeric:tabular-nums;min-width:150px}
#charts{padding:0 14px 6px}
#timeline{display:block;width:100%;height:44px;background:#fff;border:1px solid #ddd;
 cursor:pointer}
#minc{display:block;width:100%;height:130px;margin-top:6px;background:#fff;
 border:1px solid #ddd;cursor:pointer}
footer{padding:0 14px 10px}
"""

_SCRIPT = r"""
(function () {
"use strict";
var body = document.body;
window.addEventListener("error", function (e) {
  body.setAttribute("data-error", String(e.message || e));
  var n = document.getElementById("note");
  if (n) { n.textContent = "this page failed to draw: " + (e.message || e); }
});
var D = JSON.parse(document.getElementById("fleet-data").textContent);
var A = D.agents, N = A.length, FR = D.frames, F = FR.t.length;
var KIND_COLOUR = {violation: "#d00000", link_drop: "#e08000", link_restored: "#3a7bd5",
  goal_reached: "#2a9d2a", agent_lost: "#7b2cbf", command_missing: "#7b2cbf",
  fault: "#444", fault_end: "#888", controller_error: "#7b2cbf", agent_rejoined: "#3a7bd5",
  steps_missed: "#e08000"};
var TAB10 = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
  "#7f7f7f", "#bcbd22", "#17becf"];
function colour(n) {
  if (N <= 10) { return TAB10[n]; }
  return "hsl(" + Math.round(360 * n / N) + ",70%,45%)";
}
var COL = A.map(function (a, n) { return colour(n); });
var frame = 0, playing = false, simT = FR.t[0] || 0, lastWall = null;
var el = function (id) { return document.getElementById(id); };
var arena = el("arena"), tl = el("timeline"), mc = el("minc"), slider = el("slider");
var t0 = FR.t[0] || 0, t1 = FR.t[F - 1] || 0;

function fmt(v, d) { return v === null || v === undefined ? "-" : Number(v).toFixed(d); }

// ---- header, legend, notes ----
el("title").textContent = "fleet run: " + D.name;
el("info").textContent = D.mode + (D.clock ? "/" + D.clock : "") + ", " + N + " agents, " +
  D.steps + " steps (dt = " + D.dt + " s), t = " + fmt(t0, 2) + " to " + fmt(t1, 2) + " s" +
  (D.complete ? "" : ", record unfinished") + (D.reason ? ", " + D.reason : "");
var legend = el("legend");
A.forEach(function (a, n) {
  var d = document.createElement("div");
  var s = document.createElement("span");
  s.className = "sw"; s.style.background = COL[n];
  d.appendChild(s);
  var role = a.role === "leader" ? " (leader)" : "";
  d.appendChild(document.createTextNode("agent " + a.id + role));
  legend.appendChild(d);
});
var notes = ["disc O: R0 = " + D.region.R0 + ", centre (" + D.region.center.join(", ") + ")",
  D.links_drawn
    ? "grey lines: links up (in range, wireless range 2 R0 = " + 2 * D.region.R0 + ", and heard)"
    : "links not drawn (more than 2,000 allowed)",
  "dot: start, x: goal, disc: the agent to scale with its heading, red ringed x: a violation"];
if (D.stride > 1) { notes.push("one frame every " + D.stride + " steps (" + F + " frames)"); }
if (D.events.length < D.events_total) {
  notes.push(D.events.length + " of " + D.events_total + " events embedded");
}
el("note").textContent = notes.join("; ");

// ---- link states: [up at frame 0, frames it flips at] ----
function linkUp(l, f) {
  var lc = D.link_changes[l], flips = lc[1], lo = 0, hi = flips.length;
  while (lo < hi) { var m = (lo + hi) >> 1; if (flips[m] <= f) { lo = m + 1; } else { hi = m; } }
  return ((lc[0] + lo) & 1) === 1;
}
var index = {};
A.forEach(function (a, n) { index[a.id] = n; });

// ---- canvases ----
function fit(c) {
  var r = window.devicePixelRatio || 1, w = c.clientWidth || 600, h = c.clientHeight || 300;
  if (c.width !== Math.round(w * r) || c.height !== Math.round(h * r)) {
    c.width = Math.round(w * r); c.height = Math.round(h * r);
  }
  var g = c.getContext("2d");
  g.setTransform(r, 0, 0, r, 0, 0);
  return {g: g, w: w, h: h};
}
var V = D.view;
function transform(w, h) {
  var pad = 12, sx = (w - 2 * pad) / (V[1] - V[0]), sy = (h - 2 * pad) / (V[3] - V[2]);
  var s = Math.min(sx, sy);
  var ox = pad + ((w - 2 * pad) - s * (V[1] - V[0])) / 2;
  var oy = pad + ((h - 2 * pad) - s * (V[3] - V[2])) / 2;
  return {s: s, X: function (x) { return ox + s * (x - V[0]); },
    Y: function (y) { return h - oy - s * (y - V[2]); }};
}
function niceStep(span) {
  var raw = span / 8, p = Math.pow(10, Math.floor(Math.log10(raw))), m = raw / p;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
}
// a robot's body: boxes [cx, cy, length, width] in its own frame, turned by its heading
function drawBody(g, T, boxes, x, y, th) {
  var c = Math.cos(th), sn = Math.sin(th);
  g.fillStyle = "#333";
  boxes.forEach(function (b) {
    var hx = b[2] / 2, hy = b[3] / 2;
    g.beginPath();
    [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]].forEach(function (p, m) {
      var bx = b[0] + p[0], by = b[1] + p[1];
      var wx = T.X(x + c * bx - sn * by), wy = T.Y(y + sn * bx + c * by);
      if (m === 0) { g.moveTo(wx, wy); } else { g.lineTo(wx, wy); }
    });
    g.closePath(); g.fill();
  });
}
function circle(g, x, y, r) { g.beginPath(); g.arc(x, y, Math.max(r, 0.5), 0, 2 * Math.PI); }
function path(g, T, n, upto) {
  var xs = FR.x[n], ys = FR.y[n], pen = false;
  g.beginPath();
  for (var f = 0; f <= upto; f++) {
    if (xs[f] === null || ys[f] === null) { pen = false; continue; }
    if (pen) { g.lineTo(T.X(xs[f]), T.Y(ys[f])); } else { g.moveTo(T.X(xs[f]), T.Y(ys[f])); }
    pen = true;
  }
  g.stroke();
}

function drawArena() {
  var c = fit(arena), g = c.g, T = transform(c.w, c.h), s = T.s;
  g.fillStyle = "#fff"; g.fillRect(0, 0, c.w, c.h);
  // grid at a round step, with its size as the scale
  var step = niceStep(Math.max(V[1] - V[0], V[3] - V[2]));
  g.strokeStyle = "#eee"; g.lineWidth = 1; g.beginPath();
  for (var gx = Math.ceil(V[0] / step) * step; gx <= V[1]; gx += step) {
    g.moveTo(T.X(gx), T.Y(V[2])); g.lineTo(T.X(gx), T.Y(V[3]));
  }
  for (var gy = Math.ceil(V[2] / step) * step; gy <= V[3]; gy += step) {
    g.moveTo(T.X(V[0]), T.Y(gy)); g.lineTo(T.X(V[1]), T.Y(gy));
  }
  g.stroke();
  // the disc O
  g.strokeStyle = "#000"; g.lineWidth = 1.6;
  circle(g, T.X(D.region.center[0]), T.Y(D.region.center[1]), s * D.region.R0); g.stroke();
  // obstacles
  D.obstacles.forEach(function (o) {
    circle(g, T.X(o.center[0]), T.Y(o.center[1]), s * o.radius);
    g.fillStyle = "#737373"; g.fill(); g.strokeStyle = "#000"; g.lineWidth = 0.8; g.stroke();
  });
  // whole paths (faint), then trails so far
  g.lineJoin = "round";
  for (var n = 0; n < N; n++) {
    g.globalAlpha = 0.18; g.strokeStyle = COL[n]; g.lineWidth = 1.4; path(g, T, n, F - 1);
    g.globalAlpha = 1; g.lineWidth = 2; path(g, T, n, frame);
  }
  // starts and goals
  A.forEach(function (a, n) {
    g.fillStyle = COL[n]; circle(g, T.X(a.start[0]), T.Y(a.start[1]), 3); g.fill();
    var gx2 = T.X(a.goal[0]), gy2 = T.Y(a.goal[1]);
    g.strokeStyle = COL[n]; g.lineWidth = 2; g.beginPath();
    g.moveTo(gx2 - 5, gy2 - 5); g.lineTo(gx2 + 5, gy2 + 5);
    g.moveTo(gx2 - 5, gy2 + 5); g.lineTo(gx2 + 5, gy2 - 5); g.stroke();
  });
  // links in range at this frame
  var linkAlpha = Math.max(0.08, Math.min(0.55, 30 / Math.max(1, D.links.length)));
  g.strokeStyle = "rgba(90,90,90," + linkAlpha + ")"; g.lineWidth = 1; g.beginPath();
  for (var l = 0; l < D.links.length; l++) {
    if (!linkUp(l, frame)) { continue; }
    var i = index[D.links[l][0]], j = index[D.links[l][1]];
    var xi = FR.x[i][frame], yi = FR.y[i][frame], xj = FR.x[j][frame], yj = FR.y[j][frame];
    if (xi === null || yi === null || xj === null || yj === null) { continue; }
    g.moveTo(T.X(xi), T.Y(yi)); g.lineTo(T.X(xj), T.Y(yj));
  }
  g.stroke();
  // the agents: disc to scale, heading, id
  A.forEach(function (a, n) {
    var x = FR.x[n][frame], y = FR.y[n][frame], th = FR.theta[n][frame];
    if (x === null || y === null) { return; }
    var px = T.X(x), py = T.Y(y), r = Math.max(s * a.radius, 3);
    circle(g, px, py, r);
    g.globalAlpha = 0.45; g.fillStyle = COL[n]; g.fill(); g.globalAlpha = 1;
    g.strokeStyle = COL[n]; g.lineWidth = 1.5; g.stroke();
    if (th !== null) {
      var len = Math.max(1.7 * r, 10);
      g.strokeStyle = "#000"; g.lineWidth = 2; g.beginPath(); g.moveTo(px, py);
      g.lineTo(px + len * Math.cos(th), py - len * Math.sin(th)); g.stroke();
      drawBody(g, T, a.body, x, y, th);
    }
    g.fillStyle = "#000"; g.font = "bold 12px sans-serif";
    g.fillText(String(a.id), px + r + 2, py - r - 2);
  });
  // violations so far, where their agents were
  D.events.forEach(function (e) {
    if (e.kind !== "violation" || e.frame > frame) { return; }
    e.agents.forEach(function (id) {
      var n = index[id];
      if (n === undefined) { return; }
      var x = FR.x[n][e.frame], y = FR.y[n][e.frame];
      if (x === null || y === null) { return; }
      var px = T.X(x), py = T.Y(y);
      g.strokeStyle = "#d00000"; g.lineWidth = 2.5;
      circle(g, px, py, 10); g.stroke();
      g.beginPath(); g.moveTo(px - 7, py - 7); g.lineTo(px + 7, py + 7);
      g.moveTo(px - 7, py + 7); g.lineTo(px + 7, py - 7); g.stroke();
    });
  });
  // the clock and the scale
  g.fillStyle = "#000"; g.font = "bold 16px sans-serif";
  g.fillText("t = " + fmt(FR.t[frame], 2) + " s", 14, 24);
  g.font = "12px sans-serif"; g.fillStyle = "#555";
  g.fillText("grid: " + step + " m" + (D.region_in_view ? "" : "; the disc O (R0 = " +
    D.region.R0 + ") extends beyond this view"), 14, c.h - 10);
}

function tx(w, t) { return 4 + (w - 8) * (t1 > t0 ? (t - t0) / (t1 - t0) : 0); }

function drawTimeline() {
  var c = fit(tl), g = c.g;
  g.fillStyle = "#fff"; g.fillRect(0, 0, c.w, c.h);
  g.strokeStyle = "#ccc"; g.beginPath(); g.moveTo(4, c.h - 12); g.lineTo(c.w - 4, c.h - 12);
  g.stroke();
  D.events.forEach(function (e) {
    var x = tx(c.w, e.t);
    g.strokeStyle = KIND_COLOUR[e.kind] || "#444";
    g.lineWidth = e.kind === "violation" ? 2.5 : 1.5;
    g.beginPath(); g.moveTo(x, 4); g.lineTo(x, c.h - 14); g.stroke();
  });
  g.fillStyle = "#555"; g.font = "10px sans-serif";
  g.fillText("events: red violation, orange link drop, blue link restored, green goal reached",
    6, c.h - 2);
  var x = tx(c.w, FR.t[frame]);
  g.strokeStyle = "#000"; g.lineWidth = 1.5; g.beginPath(); g.moveTo(x, 0); g.lineTo(x, c.h);
  g.stroke();
}

var cvals = D.min_c.filter(function (v) { return v !== null; });
function drawMinC() {
  var c = fit(mc), g = c.g, L = 48, R = 8, TOP = 16, B = 18;
  g.fillStyle = "#fff"; g.fillRect(0, 0, c.w, c.h);
  g.fillStyle = "#222"; g.font = "11px sans-serif";
  if (!cvals.length) {
    g.fillText("min c: no collision constraint (one agent, no obstacle)", L, 14);
    return;
  }
  var lo = Math.min(0, Math.min.apply(null, cvals)), hi = Math.max.apply(null, cvals);
  if (hi <= lo) { hi = lo + 1; }
  var Y = function (v) { return TOP + (c.h - TOP - B) * (hi - v) / (hi - lo); };
  var X = function (t) { return L + (c.w - L - R) * (t1 > t0 ? (t - t0) / (t1 - t0) : 0); };
  g.strokeStyle = "#d00000"; g.setLineDash([4, 3]); g.lineWidth = 1; g.beginPath();
  g.moveTo(L, Y(0)); g.lineTo(c.w - R, Y(0)); g.stroke(); g.setLineDash([]);
  g.strokeStyle = "#1f4e9c"; g.lineWidth = 1.5; g.beginPath();
  var pen = false;
  for (var f = 0; f < F; f++) {
    var v = D.min_c[f];
    if (v === null) { pen = false; continue; }
    if (pen) { g.lineTo(X(FR.t[f]), Y(v)); } else { g.moveTo(X(FR.t[f]), Y(v)); }
    pen = true;
  }
  g.stroke();
  g.fillStyle = "#555";
  g.fillText(fmt(hi, 3), 2, Y(hi) + 4);
  if (lo < 0) { g.fillText(fmt(lo, 3), 2, Y(lo)); }
  if (Y(lo) - Y(0) > 14 || lo === 0) { g.fillText("0", 2, Y(0) + 4); }
  g.fillText(fmt(t0, 1) + " s", L, c.h - 4);
  g.fillText(fmt(t1, 1) + " s", c.w - R - 40, c.h - 4);
  var now = D.min_c[frame], least = Math.min.apply(null, cvals);
  g.fillStyle = "#222";
  g.fillText("min c over agent pairs and obstacles: now " + fmt(now, 4) + ", least " +
    fmt(least, 4) + (least < 0 ? " (violated)" : ""), L, 12);
  var x = X(FR.t[frame]);
  g.strokeStyle = "#000"; g.beginPath(); g.moveTo(x, TOP); g.lineTo(x, c.h - B); g.stroke();
}

var list = el("events"), shownUpTo = -2;
function drawEvents() {
  var seen = D.events.filter(function (e) { return e.frame <= frame; });
  if (seen.length === shownUpTo) { return; }
  shownUpTo = seen.length;
  while (list.firstChild) { list.removeChild(list.firstChild); }
  seen.slice(-60).reverse().forEach(function (e) {
    var li = document.createElement("li");
    li.className = "k-" + e.kind;
    li.textContent = "t = " + fmt(e.t, 2) + " s " + e.kind + " [" + e.agents.join(", ") + "] " +
      e.detail;
    li.addEventListener("click", function () { seek(e.frame); });
    list.appendChild(li);
  });
  if (!seen.length) {
    var li = document.createElement("li");
    li.textContent = "none yet"; li.style.listStyle = "none"; list.appendChild(li);
  }
}

function draw() {
  drawArena(); drawTimeline(); drawMinC(); drawEvents();
  slider.value = String(frame);
  el("clock").textContent = "t = " + fmt(FR.t[frame], 3) + " / " + fmt(t1, 2) + " s  (step " +
    FR.k[frame] + ")";
}

function frameAt(t) {
  var lo = 0, hi = F - 1;
  while (lo < hi) { var m = (lo + hi + 1) >> 1; if (FR.t[m] <= t) { lo = m; } else { hi = m - 1; } }
  return lo;
}
function seek(f) { frame = Math.max(0, Math.min(F - 1, f)); simT = FR.t[frame]; draw(); }
function setPlaying(on) {
  playing = on; lastWall = null;
  el("play").innerHTML = on ? "&#10074;&#10074; pause" : "&#9654; play";
  if (on) {
    if (frame >= F - 1) { seek(0); }
    window.requestAnimationFrame(tick);
  }
}
function tick(now) {
  if (!playing) { return; }
  if (lastWall !== null) {
    simT += (now - lastWall) / 1000 * Number(el("speed").value);
    var f = frameAt(simT);
    if (f !== frame) { frame = f; draw(); }
    if (frame >= F - 1) { setPlaying(false); return; }
  }
  lastWall = now;
  window.requestAnimationFrame(tick);
}
slider.max = String(F - 1);
slider.addEventListener("input", function () { seek(Number(slider.value)); });
el("play").addEventListener("click", function () { setPlaying(!playing); });
function clickSeek(ev, left, right) {
  var r = ev.currentTarget.getBoundingClientRect();
  var u = (ev.clientX - r.left - left) / Math.max(1, r.width - left - right);
  seek(frameAt(t0 + Math.max(0, Math.min(1, u)) * (t1 - t0)));
}
tl.addEventListener("click", function (ev) { clickSeek(ev, 4, 4); });
mc.addEventListener("click", function (ev) { clickSeek(ev, 48, 8); });
document.addEventListener("keydown", function (ev) {
  if (ev.target && ev.target.tagName === "SELECT") { return; }
  if (ev.key === " ") { ev.preventDefault(); setPlaying(!playing); }
  else if (ev.key === "ArrowRight") { seek(frame + 1); }
  else if (ev.key === "ArrowLeft") { seek(frame - 1); }
  else if (ev.key === "Home") { seek(0); }
  else if (ev.key === "End") { seek(F - 1); }
});
window.addEventListener("resize", draw);
var m = /[#&]t=([0-9.eE+-]+)/.exec(window.location.hash || "");
if (m) { seek(frameAt(Number(m[1]))); }
draw();
body.setAttribute("data-frames", String(F));
body.setAttribute("data-frame", String(frame));
body.setAttribute("data-ready", "1");
})();
"""
