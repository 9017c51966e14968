"""A helper process the mission starts for itself (the embedded SITL, the simulated arm
agent): in its own process, so it never competes with the app for the GIL.

1. The subclass picks free ports and gives its command line (with ``--parent-pid``, so the
   child stops when the app is gone, even after a SIGKILL).
2. :meth:`EmbeddedProcess.start` runs it in a new session and waits for its READY line;
   if the output says a port was taken meanwhile, it picks new ports and tries again.
3. :meth:`EmbeddedProcess.stop` sends SIGINT (the child's clean exit), then SIGKILL.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import threading
import time
from collections import deque

log = logging.getLogger(__name__)

PORT_TAKEN_MARKS = ("Address already in use", "cannot bind")


class PortTaken(RuntimeError):
    """The helper could not bind its ports (another process took them first)."""


def free_tcp_port(start: int | None = None, stop: int | None = None) -> int:
    """A free TCP port on loopback: any (the OS picks), or the first free in start..stop-1."""
    if start is None or stop is None:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])
    for port in range(start, stop):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free TCP port on 127.0.0.1 in {start}..{stop - 1}")


def port_range_from_env(name: str) -> tuple[int, int] | None:
    """``$name`` as ``FIRST-LAST`` -> (FIRST, LAST + 1); None when unset."""
    text = os.environ.get(name, "").strip()
    if not text:
        return None
    first, _, last = text.partition("-")
    try:
        start, stop = int(first), int(last or first) + 1
    except ValueError:
        raise ValueError(f"${name}: expected FIRST-LAST, e.g. 18050-18099; got {text!r}") from None
    if not 0 < start < stop <= 65536:
        raise ValueError(f"${name}: expected 0 < FIRST <= LAST < 65536; got {text!r}")
    return start, stop


class EmbeddedProcess:
    """Base of the embedded helpers; subclasses give :meth:`command`, :meth:`new_ports`,
    ``what`` (for messages), ``ready_prefix`` and ``port_taken`` (the error to raise)."""

    what = "helper process"
    ready_prefix = "READY"
    port_taken: type[PortTaken] = PortTaken

    def __init__(self) -> None:
        self._proc: subprocess.Popen[str] | None = None
        self._tail: deque[str] = deque(maxlen=40)
        self.ready_line = ""

    # --- what a subclass gives ------------------------------------------------------------
    def command(self) -> list[str]:
        raise NotImplementedError

    def new_ports(self) -> None:
        """Pick new ports after a PortTaken (the next try)."""
        raise NotImplementedError

    # --- lifecycle ------------------------------------------------------------------------
    def start(self, timeout_s: float = 60.0, attempts: int = 3) -> None:
        """Start it; if another process took the chosen ports meanwhile, pick new ones."""
        for attempt in range(attempts):
            try:
                self._start_once(timeout_s)
                return
            except PortTaken:
                if attempt == attempts - 1:
                    raise
                self.new_ports()

    def _start_once(self, timeout_s: float) -> None:
        cmd = self.command()
        log.info("embedded %s: %s", self.what, " ".join(cmd))
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            start_new_session=True,
        )
        ready = threading.Event()

        def reader() -> None:
            assert self._proc is not None and self._proc.stdout is not None
            for line in self._proc.stdout:
                self._tail.append(line.rstrip())
                if line.startswith(self.ready_prefix) and not ready.is_set():
                    self.ready_line = line.strip()
                    ready.set()
                log.debug("%s: %s", self.what, line.rstrip())

        threading.Thread(target=reader, name=f"{self.what}-output", daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while not ready.wait(0.1):
            if self._proc.poll() is not None or time.monotonic() > deadline:
                tail = "\n".join(self._tail)
                self.stop()
                if any(mark in tail for mark in PORT_TAKEN_MARKS):
                    raise self.port_taken(tail)
                raise RuntimeError(
                    f"embedded {self.what} did not start (exit {self._proc.returncode}):\n{tail}"
                )

    @property
    def output_tail(self) -> str:
        return "\n".join(self._tail)

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def kill(self) -> None:
        """Kill it without a word (the link-loss tests)."""
        if self._proc is not None and self._proc.poll() is None:
            os.killpg(self._proc.pid, signal.SIGKILL)
            self._proc.wait(5)

    def stop(self, timeout_s: float = 10.0) -> None:
        p = self._proc
        if p is None or p.poll() is not None:
            return
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)
