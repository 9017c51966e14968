"""Which commands survive a stale camera: one list of sources (``command_source.STOPS``)
for both robots' runtimes, decided on the enum; the drone's stream shows it end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from i2s_flight.app.runtime import FlightRuntime
from i2s_flight.autopilot.base import Telemetry
from i2s_flight.command_source import STOPS, CommandSource, is_stop
from i2s_flight.frame_clock import WallClock
from i2s_flight.safety import SafetyLimits
from i2s_flight.types import BodyVelocityCommand


def test_the_stops_are_the_deliberate_zero_commands_of_both_robots() -> None:
    assert {s.value for s in STOPS} == {"hold", "skill_hold", "abort", "land", "safe_end"}
    assert is_stop("skill_hold") and is_stop(CommandSource.SAFE_END)
    for source in ("servo", "forward", "no_fresh_command", "camera_stale", "", "ctl:3"):
        assert not is_stop(source), source
    assert CommandSource.SKILL_HOLD.is_stop and not CommandSource.SERVO.is_stop
    # The flight log's source field stays the plain name.
    assert str(CommandSource.SKILL_HOLD) == "skill_hold" and f"{CommandSource.ABORT}" == "abort"
    assert json.dumps({"source": CommandSource.HOLD}) == '{"source": "hold"}'


class _Vehicle:
    """An autopilot in offboard with a fresh position that keeps what it is sent."""

    name = "fake"
    clock = WallClock()

    def __init__(self) -> None:
        self.sent: list[BodyVelocityCommand] = []

    def telemetry(self) -> Telemetry:
        return Telemetry(
            stamp_s=5.0,
            p_ned_m=np.array([0.0, 0.0, -1.5]),
            v_ned_m_s=np.zeros(3),
            q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]),
            yaw_rad=0.0,
            in_air=True,
            heartbeat_age_s=0.1,
            position_age_s=0.05,
            position_stamp_s=5.0,
        )

    async def send_velocity_body(self, cmd: BodyVelocityCommand) -> None:
        self.sent.append(cmd)


class _Camera:
    lockstep = False

    def __init__(self, age_s: float) -> None:
        self.wall_age_s = age_s

    def age_s(self) -> float:
        return self.wall_age_s


@pytest.mark.parametrize(
    ("source", "camera_age_s", "sent_source"),
    [
        ("forward", 0.1, "forward"),  # a fresh camera: the motion goes out
        ("forward", 2.0, "camera_stale"),  # a stale one: a hold replaces it
        ("servo", 2.0, "camera_stale"),
        ("skill_hold", 2.0, "skill_hold"),  # a stop stays the skill's own
        ("land", 2.0, "land"),
        (CommandSource.SAFE_END, 2.0, "safe_end"),
    ],
)
async def test_the_drone_stream_holds_on_a_stale_camera_unless_the_command_is_a_stop(
    source: str, camera_age_s: float, sent_source: str
) -> None:
    v = _Vehicle()
    rt = FlightRuntime(v, _Camera(camera_age_s), SafetyLimits())  # type: ignore[arg-type]
    moving = source in ("forward", "servo")
    rt.command(BodyVelocityCommand(np.array([0.3 if moving else 0.0, 0.0, 0.0]), 0.0, 5.0, source))
    await rt._send_one(0.05)
    (sent,) = v.sent
    assert sent.source == sent_source
    speed = float(np.linalg.norm(sent.v_level_frd_m_s))
    assert (speed > 0.0) == (sent_source == "forward") and math.isfinite(speed)
