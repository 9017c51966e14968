"""A command run on a pseudo-terminal, and the screen a terminal would show for its output.

``rich`` draws a live display only on a terminal, and redraws it by moving the cursor up
over its last drawing: what the user sees is what is left after those moves, not the
bytes. :func:`screen` replays the bytes on a grid as a terminal does, for the controls
rich's console and ``Live`` write (an unknown one fails loudly rather than be misread).
"""

from __future__ import annotations

import os
import re
import select
import signal
import time
from collections.abc import Mapping, Sequence

_CONTROL = re.compile(r"\x1b\[(\??)([0-9;]*)([A-Za-z])|\x1b[()][0-9A-Za-z]|[\r\n\b\x07]")


def run_in_pty(
    argv: Sequence[str],
    env: Mapping[str, str],
    *,
    cwd: str | None = None,
    columns: int = 120,
    rows: int = 50,
    timeout_s: float = 300.0,
) -> tuple[int, str]:
    """(exit code, everything written) of ``argv`` run with stdin, stdout and stderr on a
    new pseudo-terminal of ``columns`` x ``rows``; killed after ``timeout_s``."""
    import fcntl
    import pty
    import struct
    import termios

    pid, fd = pty.fork()
    if pid == 0:  # the child: its size set before it starts, so rich reads this one
        try:
            fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", rows, columns, 0, 0))
            if cwd is not None:
                os.chdir(cwd)
            os.execvpe(argv[0], list(argv), dict(env))
        finally:
            os._exit(127)
    out = bytearray()
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.5)
            if not ready:
                continue
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the child closed its side (it exited)
                break
            if not chunk:
                break
            out += chunk
        else:
            os.kill(pid, signal.SIGKILL)
    finally:
        os.close(fd)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), out.decode("utf-8", "replace")


def screen(text: str, columns: int = 120) -> list[str]:
    """The lines a terminal ``columns`` wide shows (scrollback included) after ``text``."""
    lines: list[list[str]] = [[]]
    row = col = 0
    pos = 0

    def put(ch: str) -> None:
        nonlocal row, col
        if col >= columns:  # a terminal wraps when a character follows the last column
            row, col = row + 1, 0
            while len(lines) <= row:
                lines.append([])
        line = lines[row]
        line.extend(" " * (col - len(line) + 1))
        line[col] = ch
        col += 1

    for m in _CONTROL.finditer(text):
        for ch in text[pos : m.start()]:
            put(ch)
        pos = m.end()
        token = m.group(0)
        if token == "\r":
            col = 0
        elif token == "\n":
            row += 1
            while len(lines) <= row:
                lines.append([])
        elif token == "\b":
            col = max(0, col - 1)
        elif m.group(3) is None or m.group(1) or m.group(3) == "m":
            pass  # a bell, a character set, a mode (the cursor shown or hidden), a colour
        elif m.group(3) == "A":
            row = max(0, row - int(m.group(2) or 1))
        elif m.group(3) == "K":
            mode = int(m.group(2) or 0)
            line = lines[row]
            if mode == 2:
                line.clear()
            elif mode == 0:
                del line[col:]
            else:
                line[: col + 1] = " " * min(len(line), col + 1)
        else:
            raise ValueError(f"screen: unhandled control {token!r}")
    for ch in text[pos:]:
        put(ch)
    return ["".join(line).rstrip() for line in lines]
