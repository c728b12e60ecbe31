"""How big a record is a step, and what ``fleet sim`` costs recorded, at N = 4, 1,000, 10,000.

    python -m bench.record_size [--steps K] [--sizes 4,1000,10000] [--engine auto]
                                [--no-scene] [--keep DIR]

For each size it writes a scenario (N = 4: configs/paper.toml; N = 1,000: everyone hearing
everyone, as ``fleet gen --hears all`` makes it; N = 10,000: each follower hearing its 8
nearest, 3 obstacles, made here by :func:`spread`), runs ``fleet sim`` on it as a subprocess
for K steps (``stop_when_done = false``) and prints, from the record: the bytes a step of the
record's own channels (the file less its Foxglove channels, compressed; and the steps'
columns uncompressed), of the Foxglove channels, the config's bytes, the summary's, the
start-up (to step 0) and the wall time a step, and the peak RSS.

It only prints; it asserts nothing. Timings on a loaded machine are the machine's load too.
"""

from __future__ import annotations

import argparse
import math
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import PAPER, machine
from fleet.core.config import dumps_toml

#: the sizes measured by default
SIZES = (4, 1000, 10000)
FOXGLOVE = ("/fleet/scene", "/tf", "/fleet/log", "/fleet/plot")


def spread(n: int, hears: int, obstacles: int, seed: int = 0) -> dict[str, Any]:
    """``n`` agents on a jittered square lattice 1.2 m apart inside a disc, each bound 0.6 m
    along x (so goals are as far apart as starts), each follower hearing its ``hears``
    nearest (agent 1 leads, hears none), ``obstacles`` obstacles between them."""
    rng = random.Random(seed)
    side = math.ceil(math.sqrt(n * 4 / math.pi)) + 2
    pitch = 1.2
    cells = [
        (pitch * (i - side / 2), pitch * (j - side / 2))
        for i in range(side)
        for j in range(side)
        if math.hypot(i - side / 2, j - side / 2) <= side / 2
    ]
    rng.shuffle(cells)
    starts = [(x + rng.uniform(-0.1, 0.1), y + rng.uniform(-0.1, 0.1)) for x, y in cells[:n]]
    R0 = pitch * side / 2 + 3.0
    by_cell: dict[tuple[int, int], list[int]] = {}
    for a, (x, y) in enumerate(starts):
        by_cell.setdefault((math.floor(x / 3.0), math.floor(y / 3.0)), []).append(a)
    agents = []
    for a, (x, y) in enumerate(starts):
        cx, cy = math.floor(x / 3.0), math.floor(y / 3.0)
        near = [
            b
            for dx in (-1, 0, 1)
            for dy in (-1, 0, 1)
            for b in by_cell.get((cx + dx, cy + dy), [])
            if b != a
        ]
        near.sort(key=lambda b: math.hypot(starts[b][0] - x, starts[b][1] - y))
        agents.append(
            {
                "id": a + 1,
                "role": "leader" if a == 0 else "follower",
                "start": [round(x, 4), round(y, 4)],
                "goal": [round(x + 0.6, 4), round(y, 4)],
                "radius": 0.2,
                "k": 0.5 if a == 0 else 1.0,
                "lambda": 5.0,
                "hears": [] if a == 0 else [b + 1 for b in near[:hears]],
            }
        )
    obs = [
        {"center": [round(starts[a][0] + 0.6, 4), round(starts[a][1] + 0.6, 4)], "radius": 0.1}
        for a in range(1, 1 + obstacles)
    ]
    return {
        "run": {"name": f"spread{n}", "dt": 0.01, "horizon": 10.0, "stop_when_done": False},
        "region": {"center": [0.0, 0.0], "R0": round(R0, 3)},
        "obstacles": obs,
        "agents": agents,
    }


def _config(n: int, steps: int, folder: Path) -> Path:
    """The scenario file of size ``n``, run for ``steps`` steps."""
    horizon = round(steps * 0.01, 6)
    if n == 4:
        text = PAPER.read_text(encoding="utf-8")
        text = re.sub(r"horizon = [\d.]+", f"horizon = {horizon}", text)
        text = text.replace("stop_when_done = true", "stop_when_done = false")
    elif n <= 1975:
        out = folder / f"all{n}.toml"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "fleet.cli",
                "gen",
                "--agents",
                str(n),
                "--hears",
                "all",
                "--out",
                str(out),
            ],
            check=True,
            capture_output=True,
        )
        text = out.read_text(encoding="utf-8")
        text = re.sub(r"horizon = [\d.]+", f"horizon = {horizon}", text)
        text = text.replace("stop_when_done = true", "stop_when_done = false")
        if "stop_when_done" not in text:
            text = text.replace("[run]\n", "[run]\nstop_when_done = false\n", 1)
    else:
        doc = spread(n, 8, 3)
        doc["run"]["horizon"] = horizon
        text = dumps_toml(doc)
    path = folder / f"n{n}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _sizes(path: Path) -> tuple[dict[str, int], dict[str, int]]:
    """Bytes by topic, uncompressed and zstd-compressed (each topic's messages compressed
    together, as the record's chunks compress them)."""
    import zstandard
    from mcap.reader import make_reader

    raw: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            raw.setdefault(channel.topic, []).append(message.data)
    comp = zstandard.ZstdCompressor()
    packed = {t: len(comp.compress(b"".join(v))) for t, v in raw.items()}
    return {t: sum(len(m) for m in v) for t, v in raw.items()}, packed


def measure(n: int, steps: int, engine: str, scene: bool, folder: Path) -> dict[str, Any]:
    cfg = _config(n, steps, folder)
    out = folder / f"n{n}.mcap"
    cmd = [sys.executable, "-m", "fleet.cli", "sim", str(cfg), "--out", str(out)]
    cmd += ["--engine", engine, "--quiet"]
    if not scene:
        cmd.append("--no-scene")
    wrapped = ["/usr/bin/time", "-f", "%M", *cmd]
    t0 = time.perf_counter()
    proc = subprocess.run(wrapped, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    rss_kb = int(proc.stderr.strip().splitlines()[-1]) if proc.stderr.strip() else 0
    raw, packed = _sizes(out)
    file_bytes = out.stat().st_size
    per = steps + 1
    step_topics = ("/fleet/steps", "/fleet/events")
    return {
        "n": n,
        "steps": per,
        "rc": proc.returncode,
        "file_per_step": file_bytes / per,
        "steps_per_step": sum(packed.get(t, 0) for t in step_topics) / per,
        "steps_per_step_raw": sum(raw.get(t, 0) for t in step_topics) / per,
        "foxglove_per_step": sum(v for k, v in packed.items() if k in FOXGLOVE) / per,
        "config": raw.get("/fleet/config", 0),
        "summary": raw.get("/fleet/summary", 0),
        "wall": wall,
        "rss_mb": rss_kb / 1024,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--sizes", default=",".join(str(s) for s in SIZES))
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--no-scene", action="store_true")
    ap.add_argument("--keep", type=Path)
    args = ap.parse_args(argv)
    print(machine())
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        print(
            "B/step: the steps and events, zstd-compressed (and raw); the Foxglove channels,"
            " compressed; the whole file"
        )
        print(
            f"{'N':>6} {'steps':>6} {'steps B/step':>13} {'(raw)':>11} {'foxglove':>10} "
            f"{'file B/step':>12} {'config B':>9} {'summary B':>10} {'wall s':>7} {'RSS MB':>7}"
        )
        for n in (int(v) for v in args.sizes.split(",")):
            r = measure(n, args.steps, args.engine, not args.no_scene, folder)
            print(
                f"{r['n']:>6} {r['steps']:>6} {r['steps_per_step']:>13,.0f} "
                f"{r['steps_per_step_raw']:>11,.0f} {r['foxglove_per_step']:>10,.0f} "
                f"{r['file_per_step']:>12,.0f} {r['config']:>9,} {r['summary']:>10,} "
                f"{r['wall']:>7.1f} {r['rss_mb']:>7.0f}" + ("" if r["rc"] in (0, 1) else " FAILED")
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
