"""Rendering cost of the door worlds: ``door`` (paper difficulty) against ``door-easy``.

For each world and seed, the camera is put at the spawn (1.2 m up, the spawn's heading)
and at the waypoints of the oracle's expert path to the door, and every view is rendered
with the SITL's own :class:`~sitl.camera.CameraRenderer`. Prints the median render time
per frame, the bodies per scene and the ratio door / door-easy (goal: <= 1.2, the richer
doors cost about what the old ones did), measured in this one run.

    python benchmarks/world_render.py [--seeds 8] [--width 256] [--json PATH]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json

WORLDS = ("door-easy", "door")


def measure(world: str, seeds: list[int], width: int) -> dict[str, float]:
    import pybullet as pb

    from i2s_flight.foresight.oracle import DoorGeometry, camera_rotation, expert_path
    from i2s_flight.frames import make_transform
    from sitl.camera import CameraRenderer, CameraSpec
    from sitl.world import build_world

    cid = pb.connect(pb.DIRECT)
    times: list[float] = []
    bodies: list[int] = []
    try:
        for seed in seeds:
            w = build_world(world, seed, cid)
            assert w.door is not None
            renderer = CameraRenderer(w, CameraSpec(width=width, height=width))
            yaw = w.spawn_yaw_rad
            p0 = np.array([0.1 * math.cos(yaw), 0.1 * math.sin(yaw), -1.2])
            T0 = make_transform(camera_rotation(yaw, 0.0), p0)
            path = expert_path(T0, DoorGeometry.from_json(w.door.to_json()))
            renderer.render(T0)  # warm: textures uploaded
            for T in (T0, *path.waypoints):
                t0 = time.perf_counter()
                renderer.render(T)
                times.append(time.perf_counter() - t0)
            bodies.append(len(w.body_names))
            w.remove()
    finally:
        pb.disconnect(physicsClientId=cid)
    return {
        "render_ms": float(np.median(times)) * 1e3,
        "frames": float(len(times)),
        "bodies": float(np.mean(bodies)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, default=8, help="scenes per world (from 1000000)")
    ap.add_argument("--width", type=int, default=256)
    add_json_option(ap)
    args = ap.parse_args()
    seeds = list(range(1_000_000, 1_000_000 + args.seeds))
    results = {w: measure(w, seeds, args.width) for w in WORLDS}
    table = Table(title=f"Door-world render cost, {args.width} px, {args.seeds} seeds each")
    for col in ("world", "median render ms", "frames", "bodies per scene"):
        table.add_column(col, justify="right")
    for w, r in results.items():
        table.add_row(w, f"{r['render_ms']:.2f}", f"{r['frames']:.0f}", f"{r['bodies']:.1f}")
    ratio = results["door"]["render_ms"] / results["door-easy"]["render_ms"]
    table.add_row("door / door-easy (goal <= 1.2)", f"{ratio:.2f}", "", "")
    Console().print(table)
    write_json(
        args.json,
        "world_render",
        [
            Metric("render per frame, door-easy", results["door-easy"]["render_ms"], "ms"),
            Metric(
                "render per frame, door",
                results["door"]["render_ms"],
                "ms",
                "render per frame, door-easy",
            ),
            Metric("bodies per scene, door-easy", results["door-easy"]["bodies"], "count"),
            Metric(
                "bodies per scene, door",
                results["door"]["bodies"],
                "count",
                "bodies per scene, door-easy",
            ),
        ],
        width=args.width,
        seeds=args.seeds,
    )


if __name__ == "__main__":
    main()
