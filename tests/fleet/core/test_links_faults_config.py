"""``[links]`` and ``[[faults]]``: bad values exit 2 naming the field (fleet.core.config)."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from fleet.core.config import dumps_toml, load_scenario, loads_scenario
from fleet.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / "configs" / "paper.toml"
Doc = dict[str, Any]


def with_doc(change: Callable[[Doc], object]) -> str:
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    change(doc)
    return dumps_toml(doc)


def links(**values: Any) -> Callable[[Doc], None]:
    return lambda doc: doc.__setitem__("links", values)


def faults(*tables: dict[str, Any]) -> Callable[[Doc], None]:
    return lambda doc: doc.__setitem__("faults", list(tables))


BAD: list[tuple[str, Callable[[Doc], object], str, str]] = [
    ("negative latency", links(latency=-0.01), "links.latency", "-0.01"),
    ("jitter nan", links(jitter=float("nan")), "links.jitter", "nan"),
    ("loss above 1", links(loss=1.5), "links.loss", "1.5"),
    ("loss a string", links(loss="some"), "links.loss", '"some"'),
    ("burst loss 1", links(burst_loss=1.0), "links.burst_loss", "1.0"),
    ("burst length < 1", links(burst_length=0.5), "links.burst_length", "0.5"),
    ("edge loss negative", links(edge_loss=-0.1), "links.edge_loss", "-0.1"),
    ("edge start 1", links(edge_start=1.0), "links.edge_start", "1.0"),
    ("typo", links(los=0.1), "links.los", "did you mean 'loss'"),
    (
        "override unknown agent",
        links(overrides=[{"link": [2, 9], "loss": 0.5}]),
        "links.overrides[0].link",
        "no agent with id 9",
    ),
    (
        "override of a link nobody hears",
        links(overrides=[{"link": [1, 2], "loss": 0.5}]),
        "links.overrides[0].link",
        "agent 1 does not hear agent 2",
    ),
    (
        "override loss out of range",
        links(overrides=[{"link": [2, 1], "loss": 2.0}]),
        "links.overrides[0].loss",
        "2.0",
    ),
    (
        "override typo",
        links(overrides=[{"link": [2, 1], "latncy": 0.1}]),
        "links.overrides[0].latncy",
        "did you mean 'latency'",
    ),
    (
        "override link of three",
        links(overrides=[{"link": [2, 1, 3]}]),
        "links.overrides[0].link",
        "[2, 1, 3]",
    ),
    (
        "fault unknown kind",
        faults({"kind": "melt", "at": 1.0, "agent": 2}),
        "faults[0].kind",
        "melt",
    ),
    (
        "fault unknown agent",
        faults({"kind": "kill", "at": 1.0, "agent": 7}),
        "faults[0].agent",
        "7",
    ),
    (
        "fault missing agent",
        faults({"kind": "freeze", "at": 1.0, "duration": 1.0}),
        "faults[0].agent",
        "missing",
    ),
    (
        "fault beyond the horizon",
        faults({"kind": "kill", "at": 61.0, "agent": 2}),
        "faults[0].at",
        "beyond the horizon",
    ),
    (
        "fault negative time",
        faults({"kind": "kill", "at": -1.0, "agent": 2}),
        "faults[0].at",
        "-1.0",
    ),
    (
        "freeze without duration",
        faults({"kind": "freeze", "at": 1.0, "agent": 2}),
        "faults[0].duration",
        "missing",
    ),
    (
        "kill with a duration",
        faults({"kind": "kill", "at": 1.0, "agent": 2, "duration": 1.0}),
        "faults[0].duration",
        "for good",
    ),
    (
        "blackout zero duration",
        faults({"kind": "blackout", "at": 1.0, "agent": 2, "duration": 0.0}),
        "faults[0].duration",
        "0.0",
    ),
    (
        "partition of one group",
        faults({"kind": "partition", "at": 1.0, "duration": 1.0, "groups": [[1, 2]]}),
        "faults[0].groups",
        "two or more",
    ),
    (
        "partition with an unknown agent",
        faults({"kind": "partition", "at": 1.0, "duration": 1.0, "groups": [[1], [2, 8]]}),
        "faults[0].groups[1][1]",
        "no agent with id 8",
    ),
    (
        "partition with an agent twice",
        faults({"kind": "partition", "at": 1.0, "duration": 1.0, "groups": [[1, 2], [2]]}),
        "faults[0].groups[1][0]",
        "two groups",
    ),
    (
        "fault typo",
        faults({"kind": "kill", "at": 1.0, "agnet": 2}),
        "faults[0].agnet",
        "did you mean 'agent'",
    ),
]


@pytest.mark.parametrize(
    ("change", "path", "fragment"), [pytest.param(c, p, f, id=n) for n, c, p, f in BAD]
)
def test_bad_links_and_faults_name_the_field(
    change: Callable[[Doc], object], path: str, fragment: str
) -> None:
    with pytest.raises(ConfigError) as info:
        loads_scenario(with_doc(change), source="case.toml")
    err = info.value
    assert err.exit_code == 2
    paths = [p for p, _ in err.problems]
    assert path in paths, err.problems
    message = dict(err.problems)[path]
    assert fragment in message, message


def test_good_links_and_faults_load() -> None:
    text = with_doc(
        lambda doc: (
            doc.__setitem__(
                "links",
                {
                    "latency": 0.05,
                    "jitter": 0.01,
                    "loss": 0.2,
                    "burst_loss": 0.1,
                    "burst_length": 4.0,
                    "edge_loss": 0.5,
                    "overrides": [{"link": [4, 3], "loss": 0.9}],
                },
            ),
            doc.__setitem__(
                "faults",
                [
                    {"kind": "kill", "at": 3.0, "agent": 4},
                    {"kind": "freeze", "at": 1.0, "agent": 2, "duration": 0.5},
                    {"kind": "blackout", "at": 2.0, "agent": 3, "duration": 1.0},
                    {"kind": "partition", "at": 0.5, "duration": 1.0, "groups": [[1, 2], [3]]},
                ],
            ),
        )
    )
    sc = loads_scenario(text)
    assert sc.links.active and sc.links.overrides[0].loss == 0.9
    assert sc.links.overrides[0].latency is None  # inherits [links]
    assert [f.kind for f in sc.faults] == ["kill", "freeze", "blackout", "partition"]


def test_the_lossy_config_is_the_paper_with_a_lossy_radio() -> None:
    lossy = load_scenario(ROOT / "configs" / "lossy.toml")
    paper = load_scenario(PAPER)
    assert (lossy.links.latency, lossy.links.jitter, lossy.links.loss) == (0.05, 0.01, 0.2)
    assert lossy.agents == paper.agents and lossy.obstacles == paper.obstacles
    assert not paper.links.active
