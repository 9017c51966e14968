"""Mode names on the wire: every ArduCopter mode a real vehicle reports has its name."""

from __future__ import annotations

from i2s_flight.autopilot.modes import ARDUCOPTER, ARDUCOPTER_NUMBER, arducopter_mode_name


def test_arducopter_names_include_the_modes_a_real_copter_reports() -> None:
    # Issue 16 #9: TURTLE (28) was missing; BRAKE (17) is where MAVSDK's arm goes.
    assert arducopter_mode_name(28) == "TURTLE"
    assert arducopter_mode_name(17) == "BRAKE"
    assert arducopter_mode_name(4) == "GUIDED" and arducopter_mode_name(9) == "LAND"
    assert arducopter_mode_name(200) == "MODE_200"  # unknown numbers still read
    assert all(ARDUCOPTER_NUMBER[name] == n for n, name in ARDUCOPTER.items())
    assert "ENUM_END" not in ARDUCOPTER_NUMBER
