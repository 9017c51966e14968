"""Shared pieces of the foresight service tests: ports, a tiny ip2p model, the CLI service
in a subprocess.

Ports: Zenoh TCP 17600-17649 belong to tests/foresight/test_service.py (17600-17629) and
tests/foresight/test_remote_mission.py (17630-17649).
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from i2s_flight.foresight import Foresight, Observation, Subgoal
from i2s_flight.foresight.protocol import ErrorReply, ImagineReply, decode_reply
from i2s_flight.foresight.service import ForesightService
from i2s_flight.link.config import ZenohSettings, open_session

ROOT = Path(__file__).resolve().parents[2]


def endpoint(port: int) -> str:
    assert 17600 <= port <= 17649, port
    return f"tcp/127.0.0.1:{port}"


def tiny_model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path | None:
    """A tiny random ip2p model folder, built once per test session; None when torch,
    diffusers or the ip2p backend are not installed."""
    try:
        import diffusers  # noqa: F401
        import torch

        from i2s_flight.foresight import ip2p  # noqa: F401  (registers ip2p)
        from i2s_flight.foresight.models import build_pipeline, save_model
    except ImportError:
        return None
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    folder = tmp_path_factory.getbasetemp() / "tiny_ip2p"
    if not (folder / "i2s_model.json").is_file():
        torch.set_num_threads(1)
        save_model(build_pipeline("tiny", n_aux_views=0, prompt="cross the door"), folder)
    return folder


def ip2p_options(model: Path) -> list[str]:
    """The CLI arguments that serve the tiny model cheaply (4 steps, 1 torch thread)."""
    return ["--model", str(model), "--backend", "ip2p", "-o", "steps=4", "-o", "torch_threads=1"]


class ServiceProcess:
    """``python -m i2s_flight.app.cli foresight serve ARGS`` with its output collected line by
    line (stdout and stderr together); ``served`` counts the requests it answered."""

    def __init__(self, args: list[str]) -> None:
        env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "i2s_flight.app.cli", "foresight", "serve", *args],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self.ready = threading.Event()
        self.served = 0
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if line.startswith("READY "):
                self.ready.set()
            if " served in " in line:
                self.served += 1

    def wait_ready(self, timeout_s: float) -> None:
        t0 = time.monotonic()
        while not self.ready.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() - t0 > timeout_s:
                self.stop()
                raise AssertionError("the service did not print READY:\n" + self.output())

    def output(self) -> str:
        return "\n".join(self.lines[-60:])

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGTERM, then SIGKILL if it does not end within ``timeout_s``; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(5)
        return int(self.proc.returncode)


# --- in-process service helpers (test_service.py, test_remote*.py) ---------------------


class ScriptedForesight:
    """A test backend: the observation mirrored left-right, after ``delay_s``; the prompt
    "fail" raises, "wrong size" returns a subgoal of the wrong size."""

    name = "scripted"
    privileged = False

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.calls = 0
        self.closed = False

    def reset(self) -> None:
        self.calls = 0

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        self.calls += 1
        await asyncio.sleep(self.delay_s)
        if prompt == "fail":
            raise RuntimeError("the model fell over")
        rgb = np.ascontiguousarray(observation.rgb[:, ::-1])
        if prompt == "wrong size":
            rgb = rgb[1:]
        return Subgoal(rgb, observation.frame.stamp_s, self.name, {"call": self.calls})

    async def close(self) -> None:
        self.closed = True


@contextmanager
def serving(port: int, backend: Foresight, **kw: Any) -> Iterator[ForesightService]:
    session = open_session(ZenohSettings.server(endpoint(port)))
    service = ForesightService(session, backend, **kw)
    service.start()
    try:
        yield service
    finally:
        service.stop()
        session.close()


@contextmanager
def raw_client(port: int) -> Iterator[Any]:
    session = open_session(ZenohSettings.client(endpoint(port)))
    try:
        yield session
    finally:
        session.close()


def ask(session: Any, payload: bytes, timeout_s: float = 10.0) -> ImagineReply | ErrorReply:
    """One raw query (asked again while the routes are still being learnt)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.get("i2s/foresight/imagine", payload=payload, timeout=timeout_s):
            data = (
                reply.ok.payload.to_bytes()
                if reply.ok is not None
                else reply.err.payload.to_bytes()
            )
            return decode_reply(data)
        time.sleep(0.05)
    raise AssertionError("no reply")
