"""SITL real-time factor in lockstep, with and without the camera.

Prints, from one run: the real-time factor (sim seconds per wall second) of the
shim in lockstep with a controller that acknowledges every frame at once (over
real Zenoh), the same without a camera (physics + MAVLink only), the mean
render time, and the render-bound limit 1 / (camera rate x render time) with
the ratio achieved / limit (goal >= 0.8).

    python benchmarks/sitl_rtf.py [--sim-seconds 10] [--width 256] [--port 17650]
        [--instance N] [--json PATH]

``--port``: the Zenoh TCP ports (PORT with the camera, PORT + 1 without); ``--instance``:
the PX4 instance of the MAVLink ports (default: a free one in 230-239, the benchmarks').
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json


def measure(
    sim_seconds: float, width: int, camera: bool, port: int, instance: int | None = None
) -> dict[str, float]:
    from i2s_flight.app.embedded_sitl import free_instance
    from i2s_flight.link import keys
    from i2s_flight.link.config import ZenohSettings, open_session
    from sitl.camera import CameraSpec
    from sitl.sim import SimConfig, Simulator

    endpoint = f"tcp/127.0.0.1:{port}"
    spec = CameraSpec(width=width, height=width) if camera else None
    sim = Simulator(
        SimConfig(
            world="door",
            seed=1,
            lockstep=True,
            camera=spec,
            zenoh_endpoint=endpoint,
            # 230-239: the benchmarks' instances (1..99 are the missions', 100-199 the tests').
            instance=free_instance(230, 240) if instance is None else instance,
        )
    )
    client = open_session(ZenohSettings.client(endpoint))
    ack = client.declare_publisher(keys.lockstep_ack(sim.config.vehicle_name))
    got = threading.Event()

    def on_frame(sample: object) -> None:
        # Acknowledge from the attachment-free header: the frame counter.
        from i2s_flight.link.codec import decode_frame

        frame = decode_frame(sample.payload.to_bytes())  # type: ignore[attr-defined]
        ack.put(str(frame.index).encode())
        got.set()

    sub = client.declare_subscriber(keys.camera(sim.config.vehicle_name, "front"), on_frame)
    try:
        if camera:
            # Attach: run until the first ack has come back.
            deadline = time.monotonic() + 10.0
            while not sim.gate.attached and time.monotonic() < deadline:
                sim.step()
        t0_sim, t0_wall, r0, n0 = (
            sim.t_s,
            time.perf_counter(),
            sim.render_time_s,
            sim.frames_rendered,
        )
        sim.run(duration_s=sim_seconds)
        wall = time.perf_counter() - t0_wall
        frames = sim.frames_rendered - n0
        render_s = (sim.render_time_s - r0) / frames if frames else 0.0
        return {
            "sim_s": sim.t_s - t0_sim,
            "wall_s": wall,
            "rtf": (sim.t_s - t0_sim) / wall,
            "render_ms": render_s * 1e3,
            "frames": frames,
            "timeouts": sim.gate.timeouts,
            "rate_hz": spec.rate_hz if spec else 0.0,
        }
    finally:
        sub.undeclare()
        client.close()
        sim.close()


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sim-seconds", type=float, default=10.0)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--port", type=int, default=17650)
    ap.add_argument("--instance", type=int, default=None, help="PX4 instance (MAVLink ports)")
    add_json_option(ap)
    args = ap.parse_args()
    with_cam = measure(args.sim_seconds, args.width, True, args.port, args.instance)
    no_cam = measure(args.sim_seconds, args.width, False, args.port + 1, args.instance)
    limit = 1.0 / (with_cam["rate_hz"] * with_cam["render_ms"] / 1e3)
    table = Table(
        title=f"SITL real-time factor, lockstep, {args.width}x{args.width} camera at {with_cam['rate_hz']:g} Hz"
    )
    for col in ("case", "real-time factor", "render ms", "frames", "ack timeouts"):
        table.add_column(col, justify="right")
    table.add_row(
        "lockstep, camera",
        f"{with_cam['rtf']:.2f}",
        f"{with_cam['render_ms']:.2f}",
        f"{with_cam['frames']:.0f}",
        f"{with_cam['timeouts']:.0f}",
    )
    table.add_row("lockstep, no camera", f"{no_cam['rtf']:.2f}", "-", "-", "-")
    table.add_row("render-bound limit 1/(rate x render)", f"{limit:.2f}", "", "", "")
    table.add_row("achieved / limit (goal >= 0.8)", f"{with_cam['rtf'] / limit:.2f}", "", "", "")
    Console().print(table)
    cam, bare = f"{args.width} px camera", "no camera"
    write_json(
        args.json,
        "sitl_rtf",
        [
            Metric(f"sim time, lockstep + {cam}", with_cam["sim_s"], "s", f"wall time, {cam}"),
            Metric(f"wall time, {cam}", with_cam["wall_s"], "s"),
            Metric(f"sim time, lockstep, {bare}", no_cam["sim_s"], "s", f"wall time, {bare}"),
            Metric(f"wall time, {bare}", no_cam["wall_s"], "s"),
            Metric("render time per frame", with_cam["render_ms"], "ms"),
            Metric(
                "real-time factor, lockstep + camera",
                with_cam["rtf"],
                "sim-s/wall-s",
                "render-bound limit 1/(rate x render)",
            ),
            Metric("render-bound limit 1/(rate x render)", limit, "sim-s/wall-s"),
            Metric("lockstep ack timeouts", with_cam["timeouts"], "count"),
        ],
        frames=with_cam["frames"],
    )


if __name__ == "__main__":
    main()
