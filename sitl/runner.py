"""``i2s-flight sitl``: run the shim in the foreground until Ctrl-C."""

from __future__ import annotations

import errno
import logging
import os
import signal
import threading
import time
from pathlib import Path

from rich.console import Console

log = logging.getLogger(__name__)


def run_sitl(
    *,
    world: str,
    seed: int,
    lockstep: bool,
    speed: float,
    deterministic: bool = False,
    autopilot: str,
    instance: int,
    zenoh_endpoint: str | None,
    camera: dict[str, float] | None,
    gui: bool,
    record: Path | None,
    parent_pid: int | None = None,
    mavlink_key_file: Path | None = None,
    mavlink_key_env: str | None = None,
    allow_setup_signing: bool = False,
    privileged: bool = True,
    ideal: bool = False,
    prearm_s: float | None = None,
) -> int:
    import zenoh

    from i2s_flight.autopilot.signing import resolve_key
    from i2s_flight.frames import CameraMount
    from sitl.camera import CameraSpec
    from sitl.sim import SimConfig, Simulator

    console = Console(stderr=True, soft_wrap=True)  # no 80-column wrap in a log file or CI
    try:
        spec = None
        if camera is not None:
            spec = CameraSpec(
                width=int(camera["width"]),
                height=int(camera["height"]),
                rate_hz=float(camera["rate_hz"]),
                mount=CameraMount(pitch_up_deg=float(camera["pitch_up_deg"])),
            )
        cfg = SimConfig(
            world=world,
            seed=seed,
            autopilot=autopilot,
            instance=instance,
            lockstep=lockstep,
            speed=speed,
            deterministic=deterministic,
            camera=spec,
            zenoh_endpoint=zenoh_endpoint,
            record_path=record,
            privileged=privileged,
            gui=gui,
            ideal=ideal,
            prearm_s=prearm_s,
        )
        key = resolve_key(mavlink_key_file, mavlink_key_env)  # before any socket opens
        sim = Simulator(cfg)
        sim.endpoint.configure_signing(
            key, allow_setup_signing=allow_setup_signing, key_store=mavlink_key_file
        )
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            e = OSError(e.errno, busy_message(e.strerror or str(e), instance))
        console.print(f"sitl: {e.strerror or e}", style="red", markup=False, soft_wrap=True)
        return 2
    except (ValueError, KeyError) as e:
        console.print(f"sitl: {e}", style="red", markup=False, soft_wrap=True)
        return 2
    except zenoh.ZError as e:  # the endpoint could not be listened on
        console.print(
            f"sitl: {zenoh_message(str(e), zenoh_endpoint)}",
            style="red",
            markup=False,
            soft_wrap=True,
        )
        return 2
    p = sim.ports
    console.print(
        f"[bold]i2s-flight SITL[/bold] world={world} seed={seed} autopilot={autopilot} "
        f"{('deterministic lockstep' if deterministic else 'lockstep') if lockstep else f'speed x{speed:g}'}\n"
        f"  MAVLink API:  udp {p.host}:{p.api_local} -> {p.api_remote}  (client: udpin://0.0.0.0:{p.api_remote})\n"
        f"  MAVLink GCS:  udp {p.host}:{p.gcs_local} -> {p.gcs_remote}  (QGroundControl / mavproxy.py --master=udpin:0.0.0.0:{p.gcs_remote})\n"
        f"  Zenoh:        {zenoh_endpoint or 'off'}   Ctrl-C stops.\n"
        f"  Signing:      {f'on, key {key.fingerprint} ({key.source})' if key else 'off'}"
        f"{'; SETUP_SIGNING obeyed' if allow_setup_signing else ''}"
    )
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sim.start()
    # A parent process (the embedded SITL of `i2s-flight mission`) waits for this line.
    print(f"SITL READY instance={instance} zenoh={zenoh_endpoint or 'off'}", flush=True)
    try:
        last = time.monotonic()
        while not stop.wait(0.2):
            if parent_pid is not None and not process_alive(parent_pid):
                console.print(f"sitl: parent process {parent_pid} is gone; stopping")
                break
            if sim.error is not None:
                console.print(f"[red]sitl: simulator loop died: {sim.error!r}[/red]")
                return 1
            if time.monotonic() - last > 5.0:
                last = time.monotonic()
                st = sim.vehicle.state
                log.info(
                    "t=%.1f s mode=%s armed=%s p_ned=(%.2f, %.2f, %.2f) outcome=%s",
                    sim.t_s,
                    sim.commander.mode.name,
                    sim.commander.armed,
                    *st.p_ned_m,
                    sim.outcome.value,
                )
    finally:
        sim.stop()
        signal.signal(signal.SIGINT, previous)
    console.print("sitl: stopped cleanly")
    return 0


def busy_message(what: str, instance: int) -> str:
    """``MAVLink api link: cannot bind UDP 127.0.0.1:14580: Address already in use;
    instance 0 is taken (...): pick another with --instance N, e.g. --instance 1``."""
    free = next_free_instance(instance + 1)
    pick = f"e.g. --instance {free}" if free is not None else "none in 1..999 is free"
    return (
        f"{what}; instance {instance} is taken (another SITL or PX4 SITL running?): pick "
        f"another with --instance N (it offsets every MAVLink port), {pick}"
    )


def zenoh_message(error: str, endpoint: str | None) -> str:
    """Zenoh's listener error (a multi-clause Rust message) as what to do about it. The
    words "Address already in use" stay: the embedded SITL's parent retries on them."""
    if "Address already in use" in error:
        return (
            f"Zenoh endpoint {endpoint}: Address already in use (another SITL running?); pick "
            f"another with --zenoh tcp/127.0.0.1:PORT, or --zenoh none for MAVLink only"
        )
    return f"Zenoh endpoint {endpoint}: {error.split(' at /')[0]}"


def next_free_instance(start: int, stop: int = 1000) -> int | None:
    """The first instance from ``start`` whose four UDP ports (both ends of both links)
    are free, or None."""
    from i2s_flight.udp_ports import first_free_px4_instance

    return first_free_px4_instance(max(start, 1), stop)


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (a parent that is gone stops its child)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
