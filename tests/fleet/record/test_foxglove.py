"""The record's Foxglove channels, read as a viewer reads them.

Each record is a real ``fleet sim`` run (the console script, in a subprocess). It is read with
the ``mcap`` library alone, and every message is decoded with nothing but the schema stored
in the file: protobuf through the schema's FileDescriptorSet (``mcap-protobuf-support``), JSON
with ``json``. Then: the topics, schema names and encodings are Foxglove's; every frame id is
known; every scene draws the same entities under the same ids; ``log_time`` never goes back in
the file; every event is a log message, every violation an ERROR and every link drop a
WARNING; the scene and the plot say what the steps say.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from foxglove import messages as fm
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from fleet.core.config import loads_scenario
from fleet.core.errors import ConfigError
from fleet.core.wire import Step, layout_for
from fleet.record.foxglove import (
    FRAME,
    PLOT_FIELDS,
    TOPIC_LOG,
    TOPIC_PLOT,
    TOPIC_SCENE,
    TOPIC_TF,
    SceneBuilder,
    channels_for,
    rebuild,
    robot_frame,
)
from fleet.record.layout import layout_json
from fleet.record.reader import RecordData, iter_messages, read_record

REPO = Path(__file__).resolve().parents[3]
PAPER = REPO / "configs" / "paper.toml"
LOSSY_COLLISION = REPO / "configs" / "lossy_collision.toml"
_script = shutil.which("fleet", path=str(Path(sys.executable).parent))
FLEET = [_script] if _script else [sys.executable, "-m", "fleet.cli"]

#: topic -> (schema name, schema encoding, message encoding), as Foxglove wants them
FOXGLOVE = {
    TOPIC_SCENE: ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    TOPIC_TF: ("foxglove.FrameTransforms", "protobuf", "protobuf"),
    TOPIC_LOG: ("foxglove.Log", "protobuf", "protobuf"),
    TOPIC_PLOT: ("fleet.Plot", "jsonschema", "json"),
}
ERROR, WARNING, INFO = 4, 3, 2  # foxglove.Log levels


@dataclass
class Viewed:
    """What a viewer gets out of a record: every message decoded, in file order."""

    rec: RecordData
    channels: dict[str, Channel]
    schemas: dict[int, Schema]
    log_times: list[int] = field(default_factory=list)  # every message, in file order
    decoded: dict[str, list[tuple[int, Any]]] = field(default_factory=lambda: defaultdict(list))


def _sim(config: Path, out: Path) -> Path:
    res = subprocess.run(
        [*FLEET, "sim", str(config), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode in (0, 1), f"fleet sim failed:\n{res.stdout}\n{res.stderr}"
    return out


class JsonDecoderFactory(McapDecoderFactory):
    """JSON channels with a JSON schema: what a viewer does with them."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        if message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
            return json.loads
        return None


def _view(path: Path) -> Viewed:
    """Decode every message with the schemas stored in the file, and nothing else."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        v = Viewed(read_record(path), {c.topic: c for c in summary.channels.values()}, {})
        v.schemas = dict(summary.schemas)
        for _schema, channel, message, obj in reader.iter_decoded_messages(
            topics=list(FOXGLOVE), log_time_order=False
        ):
            v.decoded[channel.topic].append((message.log_time, obj))
    with open(path, "rb") as f:  # file order, as a linear reader (or a live stream) sees it
        for r in StreamReader(f).records:
            if isinstance(r, Message):
                v.log_times.append(r.log_time)
    return v


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Viewed:
    return _view(_sim(PAPER, tmp_path_factory.mktemp("scene") / "paper.mcap"))


@pytest.fixture(scope="module")
def lossy(tmp_path_factory: pytest.TempPathFactory) -> Viewed:
    return _view(_sim(LOSSY_COLLISION, tmp_path_factory.mktemp("scene") / "lossy.mcap"))


@pytest.fixture(params=["paper", "lossy"])
def viewed(request: pytest.FixtureRequest) -> Viewed:
    v: Viewed = request.getfixturevalue(request.param)
    return v


# ---- what the file holds -------------------------------------------------------------------


def test_topics_schema_names_and_encodings_are_foxglove_s(viewed: Viewed) -> None:
    for topic, (name, schema_enc, msg_enc) in FOXGLOVE.items():
        ch = viewed.channels[topic]
        schema = viewed.schemas[ch.schema_id]
        assert (schema.name, schema.encoding, ch.message_encoding) == (name, schema_enc, msg_enc)
    # the channels the record had stay as they were
    for topic, enc in (("/fleet/steps", "msgpack"), ("/fleet/events", "json")):
        assert viewed.channels[topic].message_encoding == enc
    for topic in FOXGLOVE:
        assert viewed.decoded[topic], f"no message on {topic}"


def test_log_time_never_decreases_in_the_file(viewed: Viewed) -> None:
    times = viewed.log_times
    assert len(times) > len(viewed.rec.steps) // 10  # a scene and /tf every 10 steps, at least
    back = [(n, a, b) for n, (a, b) in enumerate(itertools.pairwise(times)) if b < a]
    assert back == []


def test_every_frame_id_is_known(viewed: Viewed) -> None:
    """The robots are drawn in their own frames, which /tf places in the fixed one, every
    robot's in each message; everything else is in the fixed frame."""
    ids = viewed.rec.ids
    for _, scene in viewed.decoded[TOPIC_SCENE]:
        for e in scene.entities:
            if e.id.startswith("robot/"):
                assert e.frame_id == robot_frame(int(e.id.removeprefix("robot/")))
                assert e.frame_locked
            else:
                assert e.frame_id == FRAME
    for _, tfs in viewed.decoded[TOPIC_TF]:
        assert all(tf.parent_frame_id == FRAME for tf in tfs.transforms)
        assert [tf.child_frame_id for tf in tfs.transforms] == [robot_frame(i) for i in ids]


def test_every_scene_draws_the_same_entities_under_the_same_ids(viewed: Viewed) -> None:
    rec = viewed.rec
    want = (
        ["region"]
        + [f"obstacle/{m}" for m in range(len(rec.scenario.obstacles))]
        + [f"goal/{i}" for i in rec.ids]
        + [x for i in rec.ids for x in (f"robot/{i}", f"trail/{i}")]
        + ["links"]
    )
    scenes = viewed.decoded[TOPIC_SCENE]
    for t, scene in scenes:
        assert [e.id for e in scene.entities] == want, t
        assert not scene.deletions
        assert all(e.timestamp.seconds * 10**9 + e.timestamp.nanos == t for e in scene.entities)
    # the static ones do not move
    first = {e.id: e for e in scenes[0][1].entities}
    for _, scene in scenes[1:]:
        for e in scene.entities:
            if e.id.startswith(("region", "obstacle/", "goal/")):
                assert e.cylinders == first[e.id].cylinders and e.lines == first[e.id].lines


def test_the_scene_is_at_its_rate_and_the_last_step_is_drawn(viewed: Viewed) -> None:
    rec = viewed.rec
    every = round(1 / (rec.scenario.record.scene_rate * rec.scenario.run.dt))
    assert every == 10  # 10 Hz at dt = 0.01
    drawn = [t for t, _ in viewed.decoded[TOPIC_SCENE]]
    steps = {round(s.t * 1e9): s for s in rec.steps}
    want = [round(s.t * 1e9) for s in rec.steps if s.k % every == 0]
    if rec.steps[-1].k % every:
        want.append(round(rec.steps[-1].t * 1e9))
    assert drawn == want
    assert [t for t, _ in viewed.decoded[TOPIC_TF]] == drawn  # one message a scene
    assert all(t in steps for t in drawn)


def test_the_robots_are_where_the_steps_say(viewed: Viewed) -> None:
    rec = viewed.rec
    steps = {round(s.t * 1e9): s for s in rec.steps}
    radius = {a.id: a.radius for a in rec.scenario.agents}
    for t, scene in viewed.decoded[TOPIC_SCENE]:
        step = steps[t]
        by_id = {e.id: e for e in scene.entities}
        for a, i in enumerate(rec.ids):
            robot = by_id[f"robot/{i}"]
            (disc,) = robot.cylinders
            p = disc.pose.position  # at its frame's origin: /tf places it
            assert (p.x, p.y, p.z, disc.pose.orientation.w) == (0.0, 0.0, 0.0, 1.0)
            assert disc.size.x == pytest.approx(2 * radius[i])
            assert robot.arrows and robot.texts and robot.texts[0].text == str(i)
            trail = by_id[f"trail/{i}"].lines[0].points
            assert (trail[-1].x, trail[-1].y) == (step.x[a], step.y[a])
    for t, tfs in viewed.decoded[TOPIC_TF]:
        step = steps[t]
        for a, tf in enumerate(tfs.transforms):
            assert (tf.translation.x, tf.translation.y, tf.translation.z) == (
                step.x[a],
                step.y[a],
                0.0,
            )
            q = tf.rotation  # the heading, about z
            th = step.theta[a]
            assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, math.sin(th / 2), math.cos(th / 2))
            assert tf.timestamp.seconds * 10**9 + tf.timestamp.nanos == t


def test_an_agent_out_of_touch_is_drawn_faint_and_labelled_away(tmp_path: Path) -> None:
    from fleet.core.control import Command
    from fleet.core.wire import Event, Summary
    from fleet.record import open_recorder

    sc = loads_scenario(PAPER.read_text())
    n = len(sc.ids)
    path = tmp_path / "away.mcap"
    back = Event(step=10, t=0.1, kind="agent_rejoined", agents=[2], detail="back", value=0.1)
    with open_recorder(path, sc, mode="up", clock="realtime") as rec:
        for k in (0, 10):  # both drawn: the scene is at every 10th step
            away = [2] if k == 0 else []
            rec.write_step(
                Step(
                    k=k,
                    t=k * sc.run.dt,
                    x=[float(a) for a in range(n)],
                    y=[0.0] * n,
                    theta=[0.0] * n,
                    cmd=[Command(0.0, 0.0, 0.0, 0.0, 0)] * n,
                    heard=[[] for _ in range(n)],
                    links=[True] * len(sc.hearing_pairs()),
                    stopped=away,
                    away=away,
                    min_c_agents=[1.0] * n,
                    min_c_obstacles=[1.0] * n,
                    c_region=[1.0] * n,
                ),
                [back] if k == 10 else [],
            )
        rec.finish(Summary(steps=2, reason="horizon"))
    viewed = _view(path)
    (first, _), (second, _) = [(scene, t) for t, scene in viewed.decoded[TOPIC_SCENE]]
    robot = {e.id: e for e in first.entities}["robot/2"]
    assert robot.texts[0].text == "2 (away)" and robot.cylinders[0].color.a < 0.5
    robot = {e.id: e for e in second.entities}["robot/2"]
    assert robot.texts[0].text == "2" and robot.cylinders[0].color.a > 0.5
    (log,) = [m for _, m in viewed.decoded[TOPIC_LOG] if m.name == "agent_rejoined"]
    assert log.level == INFO and "agent_rejoined" in log.message


def _pairs_drawn(line: Any) -> set[tuple[float, float, float, float]]:
    """The segments of a LineList, as (x0, y0, x1, y1), through its indices if it has any."""
    pts = [(p.x, p.y) for p in line.points]
    idx = list(line.indices) if line.indices else list(range(len(pts)))
    assert len(idx) % 2 == 0
    return {(*pts[idx[n]], *pts[idx[n + 1]]) for n in range(0, len(idx), 2)}


def test_links_are_drawn_up_fresh_or_stale(paper: Viewed, lossy: Viewed) -> None:
    """Over the perfect radio every link in range is fresh; over the lossy one some are
    stale (the hearer had an old position) or missing (none), each in a colour of its own."""
    for viewed, stale_seen in ((paper, False), (lossy, True)):
        rec = viewed.rec
        steps = {round(s.t * 1e9): s for s in rec.steps}
        r2 = (2.0 * rec.scenario.region.R0) ** 2
        n_stale = 0
        for t, scene in viewed.decoded[TOPIC_SCENE]:
            step = steps[t]
            (links,) = [e for e in scene.entities if e.id == "links"]
            fresh, stale, missing = links.lines
            assert len({str(x.color) for x in (fresh, stale, missing)}) == 3
            n_stale += len(_pairs_drawn(stale)) + len(_pairs_drawn(missing))
            assert not (_pairs_drawn(stale) & _pairs_drawn(missing))
            # a pair with a link allowed and in range (distance < 2 R0)
            up_pairs = {
                tuple(sorted((rec.ids.index(i), rec.ids.index(j))))
                for i, j in rec.scenario.hearing_pairs()
                if (step.x[rec.ids.index(i)] - step.x[rec.ids.index(j)]) ** 2
                + (step.y[rec.ids.index(i)] - step.y[rec.ids.index(j)]) ** 2
                < r2
            }
            drawn = _pairs_drawn(fresh) | _pairs_drawn(stale) | _pairs_drawn(missing)
            want = {(step.x[a], step.y[a], step.x[b], step.y[b]) for a, b in up_pairs}
            assert drawn == want, t
        assert (n_stale > 0) == stale_seen


def test_every_event_is_logged_and_every_violation_is_an_error(viewed: Viewed) -> None:
    rec = viewed.rec
    logs = viewed.decoded[TOPIC_LOG]
    assert [(t, log.message) for t, log in logs] == [
        (round(ev.t * 1e9), ev.line()) for ev in rec.events
    ]
    for (t, log), ev in zip(logs, rec.events, strict=True):
        assert log.timestamp.seconds * 10**9 + log.timestamp.nanos == t
        assert log.name == ev.kind
        if ev.kind == "violation":
            assert log.level == ERROR
        elif ev.kind in ("link_drop", "agent_lost"):
            assert log.level == WARNING
        else:
            assert log.level in (INFO, WARNING)


def test_the_lossy_collision_has_its_violation_and_link_drops_in_the_log(lossy: Viewed) -> None:
    levels = [(log.name, log.level) for _, log in lossy.decoded[TOPIC_LOG]]
    assert levels.count(("violation", ERROR)) == 1
    assert levels.count(("link_drop", WARNING)) == 3


def test_the_plot_channel_is_flat_numbers_per_agent(viewed: Viewed) -> None:
    rec = viewed.rec
    ch = viewed.channels[TOPIC_PLOT]
    schema = json.loads(viewed.schemas[ch.schema_id].data)
    keys = ["t", "min_c"] + [f"{f}_{i}" for i in rec.ids for f in PLOT_FIELDS]
    assert list(schema["properties"]) == keys
    steps = {round(s.t * 1e9): s for s in rec.steps}
    builder = SceneBuilder(rec.scenario, rec.layout)
    plots = viewed.decoded[TOPIC_PLOT]
    assert len(plots) == len(viewed.decoded[TOPIC_SCENE])  # both at 10 Hz here
    for t, doc in plots:
        assert list(doc) == keys
        assert all(isinstance(v, float | int) and not isinstance(v, bool) for v in doc.values())
        step = steps[t]
        min_c = builder.min_c(step)
        assert doc["min_c"] == min(min_c)
        for a, i in enumerate(rec.ids):
            u, omega, V = step.cmd[a][:3]
            assert [doc[f"{f}_{i}"] for f in PLOT_FIELDS] == [
                step.x[a],
                step.y[a],
                step.theta[a],
                u,
                omega,
                V,
                min_c[a],
            ]


def test_min_c_is_the_smallest_c_an_agent_is_part_of(lossy: Viewed) -> None:
    rec = lossy.rec
    builder = SceneBuilder(rec.scenario, rec.layout)
    for r in range(0, len(rec.steps), 50):
        step = rec.steps[r].to_step()
        got = builder.min_c(step)
        for a in range(len(rec.ids)):
            cs = [step.c_region[a], step.min_c_agents[a], step.min_c_obstacles[a]]
            assert got[a] == min(cs)
    # the collision: the violating step's min c is below 0 for both, and the robots are red
    (ev,) = [e for e in rec.events if e.kind == "violation"]
    step = next(s for s in rec.steps if s.k == ev.step).to_step()
    assert all(c < 0 for c in builder.min_c(step))
    assert step.near and step.near[0][2] == ev.value  # the violating pair is a near one


def test_a_nan_c_is_the_agents_min_c_and_null_in_the_plot() -> None:
    sc = loads_scenario(PAPER.read_text())
    builder = SceneBuilder(sc, layout_for(sc))
    n = len(sc.ids)
    step = Step(
        k=0,
        t=0.0,
        x=[0.0] * n,
        y=[float(a) for a in range(n)],
        theta=[math.inf] + [0.0] * (n - 1),
        cmd=[(0.0, 0.0, 0.0, 0.0, 0)] * n,
        heard=[[] for _ in range(n)],
        links=[False] * len(sc.hearing_pairs()),
        min_c_agents=[math.nan, math.nan] + [1.0] * (n - 2),
        min_c_obstacles=[2.0] * n,
        c_region=[3.0] * n,
        near=[(0, 1, math.nan)],
    )
    got = builder.min_c(step)
    assert math.isnan(got[0]) and math.isnan(got[1]) and got[2:] == [1.0] * (n - 2)
    msgs = {topic: data for topic, _, data in builder.step(step, 0)}  # a scene: no exception
    assert set(msgs) == {TOPIC_SCENE, TOPIC_TF, TOPIC_PLOT}
    doc = json.loads(msgs[TOPIC_PLOT])
    assert doc["min_c_1"] is None and doc["min_c_3"] == 1.0


def test_the_messages_rebuilt_from_steps_and_events_are_the_stored_ones(viewed: Viewed) -> None:
    """The scene, /tf, log and plot depend on the steps and events alone: rebuilt from the
    record's rows, they are the record's byte for byte, but for the links, which need what
    each agent heard, link by link (the run hands it to the scene; the record keeps its
    count): what fleet play serves for a record made with the Foxglove channels off."""
    rec = viewed.rec
    stored = [(t, m.log_time, m.data) for t, m in iter_messages(rec.path) if t in FOXGLOVE]
    rebuilt = rebuild(rec.scenario, rec.layout, rec.steps, rec.events)
    assert [m[:2] for m in rebuilt] == [m[:2] for m in stored]
    schema = fm.SceneUpdate.get_schema()
    scene_type = _message_type(schema)
    for got, want in zip(rebuilt, stored, strict=True):
        if got[0] != TOPIC_SCENE:
            assert got == want
            continue
        a, b = scene_type.FromString(got[2]), scene_type.FromString(want[2])
        assert [e.id for e in a.entities] == [e.id for e in b.entities]
        for ea, eb in zip(a.entities, b.entities, strict=True):
            if ea.id != "links":
                assert ea == eb, ea.id


def _message_type(schema: Any) -> Any:
    """The protobuf class of a Foxglove schema, from its FileDescriptorSet alone."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(schema.data))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


# ---- [record] ------------------------------------------------------------------------------


def _with_record(section: str) -> str:
    return PAPER.read_text().replace("[network]", f"[record]\n{section}\n\n[network]", 1)


def test_the_rates_are_configurable_and_zero_writes_none() -> None:
    sc = loads_scenario(_with_record("scene_rate = 0\nplot_rate = 0"))
    assert [c.topic for c in channels_for(sc)] == [TOPIC_LOG]
    sc = loads_scenario(_with_record("scene_rate = 50.0\nplot_rate = 1000.0\ntrail = 0"))
    b = SceneBuilder(sc, layout_for(sc))
    assert (b.scene_every, b.plot_every) == (2, 1)
    assert [c.topic for c in channels_for(sc)] == [TOPIC_SCENE, TOPIC_TF, TOPIC_LOG, TOPIC_PLOT]


@pytest.mark.parametrize(
    ("section", "path", "says"),
    [
        ("scene_rate = -1.0", "record.scene_rate", "greater than or equal to 0 (got -1.0)"),
        ('plot_rate = "fast"', "record.plot_rate", 'got "fast"'),
        ("trail = nan", "record.trail", "finite number (got nan)"),
        ("scene_hz = 10", "record.scene_hz", "did you mean 'scene_rate'?"),
    ],
)
def test_a_bad_record_section_names_the_field_and_value(section: str, path: str, says: str) -> None:
    with pytest.raises(ConfigError) as err:
        loads_scenario(_with_record(section), source="x.toml")
    text = str(err.value)
    assert f"x.toml: {path}: " in text and says in text, text


# ---- the layout ----------------------------------------------------------------------------


def test_the_layout_in_docs_is_the_paper_s_and_names_every_agent() -> None:
    sc = loads_scenario(PAPER.read_text())
    doc = (REPO / "docs" / "foxglove-layout.json").read_text()
    assert doc == layout_json(sc), "regenerate: fleet layout configs/paper.toml --out docs/..."
    layout = json.loads(doc)
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["topics"] == {TOPIC_SCENE: {"visible": True}}
    assert three_d["followTf"] == FRAME
    plot = next(v for k, v in panels.items() if k.startswith("Plot!"))
    values = [p["value"] for p in plot["paths"]]
    assert values == [f"{TOPIC_PLOT}.V_{i}" for i in sc.ids] + [
        f"{TOPIC_PLOT}.min_c_{i}" for i in sc.ids
    ]
    log = next(v for k, v in panels.items() if k.startswith("RosOut!"))
    assert log["topicToRender"] == TOPIC_LOG
    # the mosaic names exactly the panels configured
    tree = layout["layout"]
    leaves: list[str] = []

    def walk(node: Any) -> None:
        if isinstance(node, str):
            leaves.append(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(tree)
    assert sorted(leaves) == sorted(panels)


def test_fleet_layout_writes_the_layout_of_a_record_or_a_config(
    paper: Viewed, tmp_path: Path
) -> None:
    out = tmp_path / "l.json"
    res = subprocess.run(
        [*FLEET, "layout", paper.rec.path, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert out.read_text() == (REPO / "docs" / "foxglove-layout.json").read_text()
    res = subprocess.run(
        [*FLEET, "layout", str(tmp_path / "missing.toml")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 2 and "missing.toml" in res.stderr and "Traceback" not in res.stderr


def test_a_link_pair_is_fresh_stale_or_missing_as_the_worse_of_its_two_links() -> None:
    """configs/paper.toml's layout (1 hears none; 2 hears 1; 3 hears 1, 2; 4 hears 1, 2, 3),
    every link in range: 3 used a fresh position of 1 and a 4-step-old one of 2, 4 none of 3."""
    from types import SimpleNamespace

    from fleet.core.config import load_scenario
    from fleet.record.foxglove import _Links

    sc = load_scenario(Path(__file__).resolve().parents[3] / "configs" / "paper.toml")
    links = _Links(sc)
    step = SimpleNamespace(
        heard=[[], [1], [1, 2], [1, 2]],
        age_steps=[[], [0], [1, 4], [0, 1]],
        links=[True] * len(sc.hearing_pairs()),
    )
    fresh, stale, missing = links.pairs(step)  # type: ignore[arg-type]

    def as_set(flat: list[int]) -> set[tuple[int, ...]]:
        return {tuple(flat[n : n + 2]) for n in range(0, len(flat), 2)}

    assert as_set(fresh) == {(0, 1), (0, 2), (0, 3), (1, 3)}
    assert as_set(stale) == {(1, 2)}
    assert as_set(missing) == {(2, 3)}


def test_each_robot_model_is_drawn_to_scale(tmp_path: Path) -> None:
    """configs/mixed.toml: the GRITSbots carry two wheels 0.032 m long, 0.105 m apart; the car
    a 0.33 m chassis ahead of its rear axle; the unicycle its disc alone (decoded from the
    record with its stored schema)."""
    cfg = tmp_path / "mixed.toml"
    text = (Path(__file__).resolve().parents[3] / "configs" / "mixed.toml").read_text()
    cfg.write_text(text.replace("horizon = 60.0", "horizon = 0.5"), encoding="utf-8")
    v = _view(_sim(cfg, tmp_path / "mixed.mcap"))
    _, scene = v.decoded[TOPIC_SCENE][0]
    robots = {e.id: e for e in scene.entities if e.id.startswith("robot/")}
    assert not robots["robot/1"].cubes
    for i in (2, 4):
        cubes = robots[f"robot/{i}"].cubes
        assert sorted(c.pose.position.y for c in cubes) == pytest.approx([-0.0525, 0.0525])
        assert all(c.size.x == pytest.approx(0.032) for c in cubes)
    (chassis,) = robots["robot/3"].cubes
    assert chassis.size.x == pytest.approx(0.33) and chassis.pose.position.x == pytest.approx(0.165)
