"""Who asked for a command: the ``source`` every robot command carries into the flight log.

One list for every robot. The runtimes decide on it: a command whose source is a *stop*
(:data:`STOPS`: a deliberate zero velocity) survives a stale camera or state as it is,
any other is replaced by a hold. The members are ``str`` (the flight log's ``source``
field stays the plain name), so a command built with ``"skill_hold"`` is the same source
as one built with ``CommandSource.SKILL_HOLD``.
"""

from __future__ import annotations

from enum import Enum


class CommandSource(str, Enum):
    # Deliberate stops (STOPS).
    HOLD = "hold"
    SKILL_HOLD = "skill_hold"  # a skill holds between its decisions
    ABORT = "abort"
    LAND = "land"
    SAFE_END = "safe_end"
    # The runtimes' own holds.
    ENGAGE = "engage"
    ENTER_OFFBOARD = "enter_offboard"
    NO_FRESH_COMMAND = "no_fresh_command"
    CAMERA_STALE = "camera_stale"
    STATE_STALE = "state_stale"
    STALE = "stale"
    # The skills' motions.
    GOTO = "goto"
    YAW = "yaw"
    FORWARD = "forward"
    ALIGN = "align"
    SERVO = "servo"
    GRASP = "grasp"

    def __str__(self) -> str:
        return self.value

    @property
    def is_stop(self) -> bool:
        return self in STOPS


#: Sources whose zero command is a deliberate stop: a stale camera or state leaves it be
#: (and adds no fault for it).
STOPS = frozenset(
    {
        CommandSource.HOLD,
        CommandSource.SKILL_HOLD,
        CommandSource.ABORT,
        CommandSource.LAND,
        CommandSource.SAFE_END,
    }
)


def is_stop(source: str) -> bool:
    """Is a command from ``source`` a deliberate stop (:data:`STOPS`)?"""
    return source in STOPS
