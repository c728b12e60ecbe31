"""A Foxglove layout for a fleet's record (``fleet layout``, ``docs/foxglove-layout.json``)."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

from fleet.record.foxglove import FRAME, PALETTE, TOPIC_LOG, TOPIC_PLOT, TOPIC_SCENE, plot_ids

if TYPE_CHECKING:
    from fleet.core.config import Scenario


def layout_json(sc: Scenario) -> str:
    """A Foxglove layout (the app's "Import from file" format) for a scenario's fleet: a 3D
    panel on /fleet/scene seen from above, centred on the disc O, a Plot panel with the V and
    min c of every agent /fleet/plot holds (the first 16; min c dashed, on the right axis), and
    a Log panel on /fleet/log."""
    ids = plot_ids(list(sc.ids))
    cx, cy = sc.region.center
    palette = ["#" + "".join(f"{round(255 * v):02x}" for v in c) for c in PALETTE]
    series: list[dict[str, Any]] = []
    for n, i in enumerate(ids):
        color = palette[n % len(palette)]
        series.append(
            {
                "value": f"{TOPIC_PLOT}.V_{i}",
                "enabled": True,
                "timestampMethod": "receiveTime",
                "label": f"V {i}",
                "color": color,
            }
        )
    for n, i in enumerate(ids):
        color = palette[n % len(palette)]
        series.append(
            {
                "value": f"{TOPIC_PLOT}.min_c_{i}",
                "enabled": True,
                "timestampMethod": "receiveTime",
                "label": f"min c {i}",
                "color": color,
                "lineStyle": "dashed",
                "yAxisId": "c",
                "useRightYAxis": True,
            }
        )
    three_d = {
        "followTf": FRAME,
        "fixedFrame": FRAME,
        "followMode": "follow-none",
        "topics": {TOPIC_SCENE: {"visible": True}},
        "cameraState": {
            "perspective": False,
            "distance": round(4.0 * sc.region.R0, 3),
            "phi": 0.0,
            "thetaOffset": 90.0,
            "targetOffset": [cx, cy, 0.0],
            "target": [0.0, 0.0, 0.0],
            "targetOrientation": [0.0, 0.0, 0.0, 1.0],
            "fovy": 45.0,
            "near": 0.01,
            "far": 5000.0,
        },
        "scene": {"transforms": {"showLabel": False}},
        "layers": {
            "grid": {
                "visible": True,
                "layerId": "foxglove.Grid",
                "frameId": FRAME,
                "size": 2 * math.ceil(sc.region.R0 + max(abs(cx), abs(cy))),
                "divisions": 2 * math.ceil(sc.region.R0 + max(abs(cx), abs(cy))),
                "lineWidth": 1,
                "color": "#248eff40",
                "position": [0, 0, 0],
                "rotation": [0, 0, 0],
            }
        },
    }
    plot = {
        "paths": series,
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "secondaryAxes": [{"id": "c", "label": "min c"}],
        "rightAxis": {"label": "min c"},
    }
    log = {"topicToRender": TOPIC_LOG, "minLogLevel": 1, "searchTerms": []}
    doc = {
        "configById": {"3D!fleet": three_d, "Plot!fleet": plot, "RosOut!fleet": log},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": "3D!fleet",
            "second": {
                "direction": "column",
                "first": "Plot!fleet",
                "second": "RosOut!fleet",
                "splitPercentage": 60,
            },
            "splitPercentage": 55,
        },
    }
    return json.dumps(doc, indent=2) + "\n"
