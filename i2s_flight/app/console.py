"""The app's one console on stderr, shared by its messages, its log records and the
mission's live display.

A ``rich.live.Live`` redraws its table by moving the cursor up over the lines it drew
last. A log record written straight to stderr lands between those lines, so the next
redraw moves up too little and leaves torn rows and stale titles behind (issue 18).
Printed through the live display's own console instead, rich puts the record above the
display and redraws the display below it. Off a terminal (a log file, CI) the console
writes the same plain lines logging's StreamHandler did: no colours, no wrapping.
"""

from __future__ import annotations

import functools
import logging

from rich.console import Console
from rich.text import Text

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


@functools.cache
def stderr_console() -> Console:
    """The process's console on stderr (one, so the log handler and a live display on it
    know of each other). ``soft_wrap``: no 80-column wrap in a log file or CI."""
    return Console(stderr=True, soft_wrap=True)


class ConsoleHandler(logging.Handler):
    """Log records as lines printed through a rich console (the app's stderr console by
    default): above a live display while one runs, a plain line otherwise."""

    def __init__(self, console: Console | None = None) -> None:
        super().__init__()
        self._console = console

    def emit(self, record: logging.LogRecord) -> None:
        try:
            console = self._console or stderr_console()
            # Text, not str: a log message is neither rich markup nor emoji codes, and
            # gets no highlighting colours.
            console.print(Text(self.format(record)), soft_wrap=True)
        except Exception:
            self.handleError(record)


def setup_logging(verbose: bool) -> None:
    """The CLI's logging: INFO (DEBUG with ``verbose``) through the stderr console."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format=LOG_FORMAT,
        handlers=[ConsoleHandler()],
    )
    # matplotlib says "generated new fontManager" at INFO on a first run: not ours to say
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
