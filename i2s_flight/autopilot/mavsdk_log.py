"""libcmavsdk's own log, taken over: every line a DEBUG record of ours (issue 18)."""

from __future__ import annotations

import atexit
import functools
import logging
import re

from mavsdk import LogLevel, log_subscribe, log_unsubscribe

# The backend's child logger: ``-v`` shows these lines under the backend's name.
native_log = logging.getLogger("i2s_flight.autopilot.mavsdk.lib")
_ANSI_ESCAPE = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def _on_native_log(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    """One libcmavsdk message as a DEBUG record; True: MAVSDK prints nothing itself."""
    where = f" ({file}:{line})" if file else ""
    text = _ANSI_ESCAPE.sub("", message).rstrip()
    native_log.debug("MAVSDK %s: %s%s", level.name.lower(), text, where)
    return True


@functools.cache  # once a process: the subscription is libcmavsdk's, not one Mavsdk's
def route_native_log() -> None:
    """Send libcmavsdk's log through ours. Left to itself it writes to stdout from its own
    threads: lines with colour codes and another clock format among ours, through the
    live display and into log files (issue 18). Its warnings and errors are DEBUG too:
    the failures the app must hear of come back from the call that failed (a
    MavsdkConnectionError, a result code, our timeouts) and it reports those itself."""
    log_subscribe(_on_native_log)
    # A MAVSDK thread left running must not call into an interpreter that is shutting down.
    atexit.register(log_unsubscribe)
