"""What a viewer shows of a run: Foxglove's standard messages, built from the record's steps.

One :class:`SceneBuilder` turns each :class:`~fleet.core.wire.Step` and
:class:`~fleet.core.wire.Event` into the messages of these channels, under Foxglove's own
schema names, so that Foxglove draws them with no plug-in:

  /fleet/scene  protobuf  foxglove.SceneUpdate    at ``[record] scene_rate`` (10 Hz): in the
                                                  fixed frame ``world``, z = 0, every entity
                                                  every time, under stable ids (below)
  /tf           protobuf  foxglove.FrameTransforms with each scene, one message: ``robot_<i>``
                                                  under ``world`` for every robot
  /fleet/log    protobuf  foxglove.Log            every event: ERROR for a violation, WARNING for
                                                  a link drop, a lost agent, a missing command,
                                                  a law that raised or steps missing from the
                                                  record, INFO for the rest (a rejoin, ...)
  /fleet/plot   json      fleet.Plot              at ``[record] plot_rate`` (10 Hz): flat numbers,
                                                  ``t``, ``min_c`` (the fleet's least c) and,
                                                  for the first :data:`PLOT_AGENTS` agents i,
                                                  ``x_i``, ``y_i``, ``theta_i``, ``u_i``,
                                                  ``omega_i``, ``V_i`` and ``min_c_i`` (the
                                                  smallest c it is part of: c_ij, c_im, c_i0);
                                                  a NaN is null

Entity ids: ``region`` (the disc O), ``obstacle/<m>``, ``goal/<i>``, ``robot/<i>`` (a disc of
its radius, a heading arrow, a label and its body to scale (:func:`_body`); grey while
stopped, faint grey and labelled ``<i> (away)`` while out of touch, red while one of its
c < 0),
``trail/<i>`` (its last ``[record] trail`` seconds, in at most 50 segments) and ``links`` (a line
for each pair of agents with a link in range: green when each agent of the pair that may hear
the other used a position of it at most one step old, orange when one used an older one,
magenta when one had none: the link's quality as the controller saw it). A fleet of more
than :data:`BIG_FLEET` agents is drawn as one entity ``goals`` and one
``robots`` (a disc and an arrow per robot, no labels, no trails: thousands of entities would
cost more than the run), and ``links`` holds the links of its near pairs only (c below
``[record] near_c``, the ones that matter for safety): what a viewer can show of it.

The messages are built with ``foxglove-sdk``'s message types and encoders; a
:class:`SceneBuilder` is one of the record's channel sinks (:class:`fleet.record.writer.Sink`),
whose messages the record's own ``mcap`` writer writes. Building the Python message objects and
the writer's per-message work (a /tf message per robot) share the cost (``bench/sim_speed.py``),
so the primitives of the static entities are built once, and only their timestamp is new in
each scene. :mod:`fleet.record.live` serves the same messages with ``foxglove-sdk``'s WebSocket
server, and :mod:`fleet.record.layout` writes a Foxglove layout for them.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt
from foxglove import messages as fm

from fleet.core.config import Scenario
from fleet.core.robots import Robot, body_boxes
from fleet.core.wire import Event, Layout, Step, sim_ns
from fleet.record.proto import (
    Template,
    entity_head,
    field,
    indices,
    points,
    sentinel,
    timestamp,
)

F64 = npt.NDArray[np.float64]

TOPIC_SCENE = "/fleet/scene"
TOPIC_TF = "/tf"
TOPIC_LOG = "/fleet/log"
TOPIC_PLOT = "/fleet/plot"
#: every Foxglove topic a record may hold, in the order they are registered
TOPICS = (TOPIC_SCENE, TOPIC_TF, TOPIC_LOG, TOPIC_PLOT)
#: the fixed frame of the scene
FRAME = "world"
PLOT_SCHEMA = "fleet.Plot"
#: the per-agent fields of /fleet/plot, each as <field>_<id>
PLOT_FIELDS = ("x", "y", "theta", "u", "omega", "V", "min_c")
#: /fleet/plot has the fields of this many agents (the first in config order): a Plot panel
#: shows no more lines than that legibly
PLOT_AGENTS = 16
#: above this many agents the robots and goals are one entity each, without labels or trails
BIG_FLEET = 64
#: up to this many allowed links every link in range is drawn; above, those of near pairs
ALL_LINKS = 2000

#: events at WARNING in /fleet/log (a violation is an ERROR, anything else INFO)
WARNING_KINDS = frozenset(
    {"link_drop", "agent_lost", "command_missing", "controller_error", "steps_missed"}
)

PALETTE = (
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.09, 0.75, 0.81),
    (0.74, 0.74, 0.13),
)
_GREY = (0.55, 0.55, 0.55)
_RED = (0.90, 0.10, 0.10)
_FRESH = (0.20, 0.80, 0.30)
_STALE = (1.00, 0.55, 0.00)
_MISSING = (0.85, 0.10, 0.45)
#: the disc O is drawn as a polygon of this many sides
_CIRCLE_SIDES = 64
_LINE_LIST = fm.LinePrimitiveLineType.LineList
#: a trail keeps at most this many points (besides the current position)
_TRAIL_POINTS = 50
_DISC_HEIGHT = 0.02


def robot_frame(agent_id: int) -> str:
    """The frame of agent ``agent_id`` in /tf."""
    return f"robot_{agent_id}"


def _hue(a: int) -> tuple[float, float, float]:
    """The colour of the agent at index ``a``."""
    return PALETTE[a % len(PALETTE)]


def _color(rgb: tuple[float, float, float], a: float) -> fm.Color:
    return fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _rotation(theta: float) -> fm.Quaternion:
    """The quaternion of a heading ``theta`` about z (none for a non-finite one)."""
    half = 0.5 * theta if math.isfinite(theta) else 0.0
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _body(robot: Robot, color: fm.Color, radius: float = 0.2) -> list[fm.CubePrimitive]:
    """A robot's body beside its disc, to scale, in its own frame (x ahead): its boxes
    (fleet.core.robots.body_boxes), a wheel as tall as it is long, a chassis or a rotor
    flat."""
    tall = {"diff_drive": 1.0, "bicycle": 0.05, "double_integrator": 0.2}.get(robot.model, 0.0)
    return [
        fm.CubePrimitive(
            pose=_pose(cx, cy),
            size=fm.Vector3(x=length, y=width, z=tall * length),
            color=color,
        )
        for cx, cy, length, width in body_boxes(robot, radius)
    ]


def _pose(x: float, y: float, theta: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=0.0), orientation=_rotation(theta))


@dataclass(frozen=True)
class ChannelSpec:
    """One Foxglove channel: its topic, schema and message encoding."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" | "jsonschema"
    schema: bytes
    message_encoding: str  # "protobuf" | "json"


def every_steps(rate: float, dt: float) -> int:
    """A channel at ``rate`` Hz is written every this many steps (0: never)."""
    if rate <= 0.0:
        return 0
    return max(1, round(1.0 / (rate * dt)))


def plot_ids(ids: Sequence[int]) -> list[int]:
    """The agents whose fields /fleet/plot holds: the first :data:`PLOT_AGENTS`."""
    return list(ids[:PLOT_AGENTS])


def plot_schema(ids: Sequence[int]) -> bytes:
    """The JSON schema of /fleet/plot for these agents (:func:`plot_ids` of them): every
    property a number (or null)."""
    props: dict[str, Any] = {"t": {"type": "number"}, "min_c": {"type": ["number", "null"]}}
    for i in plot_ids(ids):
        for f in PLOT_FIELDS:
            props[f"{f}_{i}"] = {"type": ["number", "null"]}
    doc = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": PLOT_SCHEMA,
        "type": "object",
        "properties": props,
        "required": list(props),
    }
    return json.dumps(doc).encode()


from fleet.record.columns import StepRow  # noqa: E402
from fleet.record.writer import Msg  # noqa: E402 - beside the sink it types


def channels_for(sc: Scenario) -> list[ChannelSpec]:
    """The Foxglove channels of a scenario's record, as its ``[record]`` rates make them:
    /fleet/scene and /tf unless ``scene_rate = 0``, /fleet/log always, /fleet/plot unless
    ``plot_rate = 0``."""
    kinds: list[tuple[str, Any]] = []
    if every_steps(sc.record.scene_rate, sc.run.dt):
        kinds += [(TOPIC_SCENE, fm.SceneUpdate), (TOPIC_TF, fm.FrameTransforms)]
    kinds.append((TOPIC_LOG, fm.Log))
    out: list[ChannelSpec] = []
    for topic, kind in kinds:
        s = kind.get_schema()
        out.append(ChannelSpec(topic, s.name, s.encoding, bytes(s.data), "protobuf"))
    if every_steps(sc.record.plot_rate, sc.run.dt):
        out.append(ChannelSpec(TOPIC_PLOT, PLOT_SCHEMA, "jsonschema", plot_schema(sc.ids), "json"))
    return out


class SceneBuilder:
    """Builds the Foxglove messages of one run, step by step (see the module's docstring).

    :meth:`step` returns the messages due at a step (none, most steps), :meth:`event` the log
    message of an event and :meth:`last` the scene of the last step seen when it was not
    already drawn. The same steps make the same bytes, which is why ``fleet sim`` and a
    lockstep ``fleet up`` record the same scene."""

    def __init__(self, sc: Scenario, layout: Layout) -> None:
        self.ids = list(layout.ids)
        n = len(self.ids)
        dt = sc.run.dt
        self.big = n > BIG_FLEET
        self.scene_every = every_steps(sc.record.scene_rate, dt)
        self.plot_every = every_steps(sc.record.plot_rate, dt)
        # a trail point every ``_trail_every`` scenes, ``_trail_len`` of them: the last
        # ``trail`` seconds in at most _TRAIL_POINTS points, and the current position
        scenes = math.ceil(sc.record.trail / (self.scene_every * dt)) if self.scene_every else 0
        self._trail_every = max(1, math.ceil(scenes / _TRAIL_POINTS))
        trail = sc.record.trail > 0 and not self.big
        self._trail_len = math.ceil(scenes / self._trail_every) if trail else 0
        self._scenes = 0
        self._radius = [a.radius for a in sc.agents]
        self._links = _Links(sc)
        self._trails: list[deque[bytes]] = [deque(maxlen=self._trail_len) for _ in self.ids]
        self._trail_kept = [b""] * len(self.ids)
        self._last: tuple[Step, int] | None = None
        self._scene_k = -1  # the last step drawn in a scene, and in the plot
        self._plot_k = -1
        self._plot_keys = [[f"{f}_{i}" for f in PLOT_FIELDS] for i in plot_ids(self.ids)]
        self._plot_enc = msgspec.json.Encoder()
        self._colors = [_color(_hue(a), 0.9) for a in range(n)]
        self._grey = _color(_GREY, 0.9)
        self._faint = _color(_GREY, 0.35)
        self._red = _color(_RED, 0.95)
        self._white = _color((1.0, 1.0, 1.0), 1.0)
        self._fresh = _color(_FRESH, 0.8)
        self._stale = _color(_STALE, 0.9)
        self._missing = _color(_MISSING, 0.9)
        self._trail_colors = [_color(_hue(a), 0.6) for a in range(n)]
        self._sizes = [fm.Vector3(x=2 * r, y=2 * r, z=_DISC_HEIGHT) for r in self._radius]
        self._static = self._static_parts(sc)
        self._frames = [robot_frame(i) for i in self.ids]
        self._index = {i: a for a, i in enumerate(self.ids)}
        self._build_templates(sc)
        self.channels = channels_for(sc)

    def _static_parts(self, sc: Scenario) -> list[tuple[str, dict[str, Any]]]:
        """The entities that never move, as (id, primitives) built once: the disc O, the
        obstacles and the goals (one entity of them all in a big fleet)."""
        cx, cy = sc.region.center
        R0 = sc.region.R0
        ring = [
            fm.Point3(
                x=cx + R0 * math.cos(2 * math.pi * n / _CIRCLE_SIDES),
                y=cy + R0 * math.sin(2 * math.pi * n / _CIRCLE_SIDES),
                z=0.0,
            )
            for n in range(_CIRCLE_SIDES)
        ]
        parts: list[tuple[str, dict[str, Any]]] = [
            (
                "region",
                {
                    "lines": [
                        fm.LinePrimitive(
                            type=fm.LinePrimitiveLineType.LineLoop,
                            thickness=0.03,
                            points=ring,
                            color=_color((0.6, 0.6, 0.7), 0.8),
                        )
                    ]
                },
            )
        ]
        for m, ob in enumerate(sc.obstacles):
            d = 2 * ob.radius
            parts.append(
                (
                    f"obstacle/{m}",
                    {
                        "cylinders": [
                            fm.CylinderPrimitive(
                                pose=_pose(ob.center[0], ob.center[1]),
                                size=fm.Vector3(x=d, y=d, z=0.1),
                                bottom_scale=1.0,
                                top_scale=1.0,
                                color=_color((0.35, 0.35, 0.35), 1.0),
                            )
                        ]
                    },
                )
            )
        goals: list[tuple[str, dict[str, Any]]] = []
        for a, ag in enumerate(sc.agents):
            g = ag.goal
            disc = fm.CylinderPrimitive(
                pose=_pose(g[0], g[1]),
                size=self._sizes[a],
                bottom_scale=1.0,
                top_scale=1.0,
                color=_color(_hue(a), 0.3),
            )
            label = fm.TextPrimitive(
                pose=_pose(g[0], g[1] - self._radius[a] - 0.15),
                billboard=True,
                font_size=12.0,
                scale_invariant=True,
                color=_color(_hue(a), 0.8),
                text=f"goal {ag.id}",
            )
            goals.append((f"goal/{ag.id}", {"cylinders": [disc], "texts": [label]}))
        if self.big:
            discs = [c for _, prims in goals for c in prims["cylinders"]]
            return [*parts, ("goals", {"cylinders": discs})]
        return parts + goals

    def min_c(self, step: Step) -> list[float]:
        """For each agent, the smallest c it is part of (c_ij, c_im, c_i0), NaN if one is."""
        out = []
        for a, o, r in zip(step.min_c_agents, step.min_c_obstacles, step.c_region, strict=True):
            m = r
            if a < m or a != a:
                m = a
            if (o < m or o != o) and m == m:
                m = o
            out.append(m)
        return out

    # ---- messages ----
    def step(self, step: Step, t_ns: int) -> list[Msg]:
        """The messages due at this step (``t_ns``: its log time): the scene and /tf, and the
        plot, each at its rate."""
        self._last = (step, t_ns)
        k = step.k
        scene = bool(self.scene_every) and k % self.scene_every == 0
        plot = bool(self.plot_every) and k % self.plot_every == 0
        return self._due(step, t_ns, scene, plot) if scene or plot else []

    def wants(self, k: int) -> bool:
        """Is a scene or a plot due at step k?"""
        return bool(self.scene_every and k % self.scene_every == 0) or bool(
            self.plot_every and k % self.plot_every == 0
        )

    def last(self) -> list[Msg]:
        """The scene and the plot of the last step seen, each unless it was drawn already."""
        if self._last is None:
            return []
        step, t_ns = self._last
        scene = bool(self.scene_every) and step.k != self._scene_k
        plot = bool(self.plot_every) and step.k != self._plot_k
        return self._due(step, t_ns, scene, plot) if scene or plot else []

    def _due(self, step: Step, t_ns: int, scene: bool, plot: bool) -> list[Msg]:
        min_c = self.min_c(step)
        out: list[Msg] = []
        if scene:
            self._scene_k = step.k
            out += self._scene(step, t_ns, min_c)
        if plot:
            self._plot_k = step.k
            out.append(self._plot(step, t_ns, min_c))
        return out

    def event(self, ev: Event, t_ns: int) -> list[Msg]:
        """The /fleet/log message of an event (one)."""
        if ev.kind == "violation":
            level = fm.LogLevel.Error
        elif ev.kind in WARNING_KINDS:
            level = fm.LogLevel.Warning
        else:
            level = fm.LogLevel.Info
        sec, nsec = divmod(t_ns, 1_000_000_000)
        log = fm.Log(
            timestamp=fm.Timestamp(sec, nsec),
            level=level,
            message=ev.line(),
            name=ev.kind,
        )
        return [(TOPIC_LOG, t_ns, log.encode())]

    def _plot(self, step: Step, t_ns: int, min_c: list[float]) -> Msg:
        lo = math.inf
        for c in min_c:
            if c < lo or c != c:
                lo = c
                if c != c:
                    break
        doc: dict[str, float] = {"t": step.t, "min_c": lo}
        for keys, x, y, th, cmd, c in zip(
            self._plot_keys, step.x, step.y, step.theta, step.cmd, min_c, strict=False
        ):
            doc[keys[0]] = x
            doc[keys[1]] = y
            doc[keys[2]] = th
            doc[keys[3]] = cmd[0]
            doc[keys[4]] = cmd[1]
            doc[keys[5]] = cmd[2]
            doc[keys[6]] = c
        return (TOPIC_PLOT, t_ns, self._plot_enc.encode(doc))

    # ---- the scene, as bytes ----
    def _build_templates(self, sc: Scenario) -> None:
        """The scene's and /tf's bytes, built once: static entities whole, the robots and
        their transforms as :class:`~fleet.record.proto.Template` s (slots: x, y, the
        heading's quaternion z and w, and for a robot's disc its colour r, g, b, a)."""
        n = len(self.ids)
        self._static_bytes = [
            fm.SceneEntity(frame_id=FRAME, id=eid, **prims).encode() for eid, prims in self._static
        ]

        def pose(i: int) -> fm.Pose:
            return fm.Pose(
                position=fm.Vector3(x=sentinel(0, i), y=sentinel(1, i), z=0.0),
                orientation=fm.Quaternion(x=0.0, y=0.0, z=sentinel(2, i), w=sentinel(3, i)),
            )

        def disc(i: int) -> fm.CylinderPrimitive:
            col = fm.Color(r=sentinel(4, i), g=sentinel(5, i), b=sentinel(6, i), a=sentinel(7, i))
            return fm.CylinderPrimitive(
                pose=pose(i), size=self._sizes[i], bottom_scale=1.0, top_scale=1.0, color=col
            )

        def arrow(i: int) -> fm.ArrowPrimitive:
            r = self._radius[i]
            return fm.ArrowPrimitive(
                pose=pose(i),
                shaft_length=1.2 * r,
                shaft_diameter=0.25 * r,
                head_length=0.6 * r,
                head_diameter=0.6 * r,
                color=self._white,
            )

        if self.big:
            robots = fm.SceneEntity(
                frame_id=FRAME,
                id="robots",
                cylinders=[disc(i) for i in range(n)],
                arrows=[arrow(i) for i in range(n)],
            ).encode()
            self._robots_t = Template(robots, 8, n)
        else:
            # each robot in its own frame (its /tf transform), frame-locked: its entity's
            # bytes never change but for the colour, one of three
            self._robot_bytes = [self._robot_variants(sc, a) for a in range(n)]
        tfs = [
            fm.FrameTransform(
                parent_frame_id=FRAME,
                child_frame_id=frame,
                translation=fm.Vector3(x=sentinel(0, i), y=sentinel(1, i), z=0.0),
                rotation=fm.Quaternion(x=0.0, y=0.0, z=sentinel(2, i), w=sentinel(3, i)),
            ).encode()
            for i, frame in enumerate(self._frames)
        ]
        self._tf_t = Template(b"".join(tfs), 4, n)
        self._tf_ends = np.cumsum([len(t) for t in tfs]).tolist()
        self._trail_heads = [
            fm.SceneEntity(frame_id=FRAME, id=f"trail/{i}").encode() for i in self.ids
        ]
        self._trail_lines = [
            fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip,
                thickness=0.02,
                color=self._trail_colors[a],
            ).encode()
            for a in range(n)
        ]
        self._links_head = fm.SceneEntity(frame_id=FRAME, id="links").encode()
        self._link_lines = [
            fm.LinePrimitive(type=_LINE_LIST, thickness=0.02, color=c).encode()
            for c in (self._fresh, self._stale, self._missing)
        ]
        rgba = np.array([(*_hue(a), 0.9) for a in range(n)], dtype=np.float64).reshape(n, 4)
        self._rgba = rgba
        self._rgba4 = [tuple(row) for row in rgba.tolist()]
        self._rgba_grey = np.array((*_GREY, 0.9))
        self._rgba_faint = np.array((*_GREY, 0.35))
        self._rgba_red = np.array((*_RED, 0.95))

    def _robot_variants(self, sc: Scenario, a: int) -> tuple[bytes, bytes, bytes, bytes]:
        """Robot ``a``'s entity in its own frame: own colour, grey (stopped), red (c < 0),
        faint and labelled ``(away)`` (out of touch); a real robot's label says
        ``(external)``."""
        r = self._radius[a]
        origin = _pose(0.0, 0.0)
        out = []
        me = str(self.ids[a])
        if sc.agent(self.ids[a]).external:
            me += " (external)"  # a real robot in the loop
        body = _body(sc.robot_of(self.ids[a]), self._white, r)
        for color, label in (
            (self._colors[a], me),
            (self._grey, me),
            (self._red, me),
            (self._faint, f"{me} (away)"),
        ):
            out.append(
                fm.SceneEntity(
                    frame_id=self._frames[a],
                    id=f"robot/{self.ids[a]}",
                    frame_locked=True,
                    cylinders=[
                        fm.CylinderPrimitive(
                            pose=origin,
                            size=self._sizes[a],
                            bottom_scale=1.0,
                            top_scale=1.0,
                            color=color,
                        )
                    ],
                    cubes=body,
                    arrows=[
                        fm.ArrowPrimitive(
                            pose=origin,
                            shaft_length=1.2 * r,
                            shaft_diameter=0.25 * r,
                            head_length=0.6 * r,
                            head_diameter=0.6 * r,
                            color=self._white,
                        )
                    ],
                    texts=[
                        fm.TextPrimitive(
                            pose=origin,
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=self._white,
                            text=label,
                        )
                    ],
                ).encode()
            )
        return out[0], out[1], out[2], out[3]

    def _colours(self, step: Step, min_c: list[float]) -> F64:
        """Each robot's disc colour: faint while away, grey while stopped, red while one of
        its c < 0 (or NaN), else its own."""
        rgba = self._rgba.copy()
        bad = ~(np.asarray(min_c, dtype=np.float64) >= 0.0)
        rgba[bad] = self._rgba_red
        if step.stopped:
            index = self._index
            rgba[[index[i] for i in step.stopped if i in index]] = self._rgba_grey
        if step.away:
            rgba[[self._index[i] for i in step.away if i in self._index]] = self._rgba_faint
        return rgba

    def _fill(self, step: Step, min_c: list[float]) -> None:
        """The transforms' template (and a big fleet's robots') filled with this step's
        poses (and colours): numpy across a big fleet, plain Python for a few robots."""
        tf = self._tf_t
        if self.big:
            rob = self._robots_t
            x = np.asarray(step.x, dtype=np.float64)
            y = np.asarray(step.y, dtype=np.float64)
            th = np.asarray(step.theta, dtype=np.float64)
            half = np.where(np.isfinite(th), 0.5 * np.nan_to_num(th), 0.0)
            pose = (x, y, np.sin(half), np.cos(half))
            for slot, values in enumerate(pose):
                rob.fill(slot, values)
                tf.fill(slot, values)
            rgba = self._colours(step, min_c)
            for c in range(4):
                rob.fill(4 + c, rgba[:, c])
            return
        qz: list[float] = []
        qw: list[float] = []
        for t in step.theta:
            h = 0.5 * t if math.isfinite(t) else 0.0
            qz.append(math.sin(h))
            qw.append(math.cos(h))
        for slot, vals in enumerate((step.x, step.y, qz, qw)):
            tf.put(slot, vals)

    def _scene(self, step: Step, t_ns: int, min_c: list[float]) -> list[Msg]:
        sec, nsec = divmod(t_ns, 1_000_000_000)
        ts = timestamp(1, sec, nsec)
        self._fill(step, min_c)
        lt = len(ts)
        out = [entity_head(lt + len(body)) + ts + body for body in self._static_bytes]
        if self.big:
            out.append(field(2, ts + self._robots_t.bytes))
        else:
            stopped = step.stopped
            away = step.away
            trails = self._trail_bytes(step) if self._trail_len else None
            for a, (i, c) in enumerate(zip(self.ids, min_c, strict=True)):
                look = (
                    3
                    if away and i in away
                    else 1
                    if stopped and i in stopped
                    else 0
                    if c >= 0.0
                    else 2
                )
                body = self._robot_bytes[a][look]
                out.append(entity_head(lt + len(body)) + ts + body)
                if trails is not None:
                    out.append(entity_head(lt + len(trails[a])) + ts + trails[a])
        out.append(field(2, ts + self._links_bytes(step)))
        scene = b"".join(out)
        view = self._tf_t.bytes
        start = 0
        tfs = []
        for end in self._tf_ends:
            tfs.append(field(1, ts + view[start:end]))
            start = end
        return [(TOPIC_SCENE, t_ns, scene), (TOPIC_TF, t_ns, b"".join(tfs))]

    def _trail_bytes(self, step: Step) -> list[bytes]:
        """Each robot's trail entity (without its timestamp): its last positions, kept every
        ``_trail_every`` scenes, and its current one."""
        keep = self._scenes % self._trail_every == 0  # this position stays in the trail
        self._scenes += 1
        out = []
        kept = self._trail_kept
        for a, (x, y) in enumerate(zip(step.x, step.y, strict=True)):
            if keep:
                self._trails[a].append(points([x], [y]))
                kept[a] = b"".join(self._trails[a])
                pts = kept[a]
            else:
                pts = kept[a] + points([x], [y])
            out.append(self._trail_heads[a] + field(11, self._trail_lines[a] + pts))
        return out

    def _links_bytes(self, step: Step) -> bytes:
        """The ``links`` entity (without its timestamp): a LineList of the fresh pairs, one
        of the stale and one of those missing a position, over the points of the robots they
        join."""
        fresh, stale, missing = self._links.pairs(step)
        used = sorted(set(fresh) | set(stale) | set(missing))
        where = {a: n for n, a in enumerate(used)}
        pts = points([step.x[a] for a in used], [step.y[a] for a in used]) if used else b""
        body = self._links_head
        for idx, line in zip((fresh, stale, missing), self._link_lines, strict=True):
            extra = pts + indices([where[a] for a in idx]) if idx else b""
            body += field(11, line + extra)
        return body


class _Links:
    """Which pairs of agents the scene links, fresh or stale, from a step's in-memory link
    flags and heard lists (none of which the record stores).

    Up to :data:`ALL_LINKS` allowed links: every pair with a link in range. Above: the near
    pairs of the step (c < near_c) with a link allowed and in range (distance < 2 R0), so
    that a scene costs O(near pairs x neighbours), never O(links)."""

    def __init__(self, sc: Scenario) -> None:
        ids = list(sc.ids)
        self._ids = ids
        index = {i: a for a, i in enumerate(ids)}
        links = sc.hearing_pairs()
        self.all = len(links) <= ALL_LINKS
        self._r2 = (2.0 * sc.region.R0) ** 2
        self._hears_all = {a.id for a in sc.agents if a.hears == "all"}
        self._hears = {a.id: frozenset(a.hears) for a in sc.agents if a.hears != "all"}
        # the links as pairs of agents: for each pair, its links (layout index, hearer, heard)
        by_pair: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
        if self.all:
            for n, (i, j) in enumerate(links):
                a, b = index[i], index[j]
                by_pair.setdefault((min(a, b), max(a, b)), []).append((n, a, j))
        self._link_pairs = sorted(by_pair.items())

    def _may_hear(self, i: int, j: int) -> bool:
        if i in self._hears_all:
            return i != j
        return j in self._hears.get(i, ())

    def pairs(self, step: Step) -> tuple[list[int], list[int], list[int]]:
        """The fresh pairs, the stale (an agent of the pair that may hear the other used an
        older position of it) and the missing (one used none), each as a flat list of agent
        indices. A pair is as bad as the worse of its two links."""
        out: tuple[list[int], list[int], list[int]] = ([], [], [])
        heard = step.heard
        ages = step.age_steps
        # for each hearer, the ids it used a position of at most one step old, and any
        used: list[tuple[set[int], set[int]] | None] = [None] * len(self._ids)

        def quality(hearer: int, j: int) -> int:
            """0 fresh, 1 stale, 2 missing: what ``hearer`` had of j."""
            got = used[hearer]
            if got is None:
                mine = heard[hearer] if hearer < len(heard) else []
                new = (
                    {x for x, g in zip(mine, ages[hearer], strict=False) if g <= 1}
                    if ages
                    else set(mine)
                )
                got = used[hearer] = (new, set(mine))
            return 0 if j in got[0] else 1 if j in got[1] else 2

        if self.all:
            links = step.links
            for (a, b), members in self._link_pairs:
                up = False
                worst = 0
                for n, hearer, j in members:
                    if n < len(links) and links[n]:
                        up = True
                        if worst < 2:
                            worst = max(worst, quality(hearer, j))
                if up:
                    out[worst].extend((a, b))
            return out
        ids = self._ids
        xs, ys = step.x, step.y
        for a, b, _c in step.near:
            dx = xs[a] - xs[b]
            dy = ys[a] - ys[b]
            if not dx * dx + dy * dy < self._r2:
                continue
            i, j = ids[a], ids[b]
            ab, ba = self._may_hear(i, j), self._may_hear(j, i)
            if not (ab or ba):
                continue
            worst = max(quality(a, j) if ab else 0, quality(b, i) if ba else 0)
            out[worst].extend((a, b))
        return out


def rebuild(
    sc: Scenario, layout: Layout, steps: Iterable[Step | StepRow], events: Sequence[Event]
) -> list[Msg]:
    """The Foxglove messages of a run from its steps (or a record's rows, whose links are not
    kept) and events, in the order the Recorder writes them (a step's events, then its
    scene), and the last step's scene."""
    builder = SceneBuilder(sc, layout)
    by_step: dict[int, list[Event]] = {}
    for ev in events:
        by_step.setdefault(ev.step, []).append(ev)
    out: list[Msg] = []
    for item in steps:
        step = item.to_step() if isinstance(item, StepRow) else item
        for ev in by_step.get(step.k, []):
            out += builder.event(ev, sim_ns(ev.t))
        out += builder.step(step, sim_ns(step.t))
    out += builder.last()
    return out
