"""AckPacer: unread lockstep frames are acknowledged no faster than the wall clock."""

from __future__ import annotations

import pytest

from i2s_flight.app.ack_pacer import AckPacer


def test_a_simulator_running_ahead_is_held_back_to_real_time() -> None:
    p = AckPacer()
    assert p.delay_s(10.0, 100.0) == 0.0  # the first frame starts the pacing
    # Frames every 1/30 s of sim time arriving at once in wall time: each waits its turn.
    assert p.delay_s(10.0 + 1 / 30, 100.0) == pytest.approx(1 / 30)
    assert p.delay_s(10.5, 100.1) == pytest.approx(0.4)


def test_a_simulator_behind_the_wall_is_never_raced() -> None:
    p = AckPacer(max_behind_s=0.25)
    p.delay_s(0.0, 0.0)
    assert p.delay_s(0.1, 0.2) == 0.0  # slightly behind: no wait
    assert p.delay_s(0.2, 1.0) == 0.0  # far behind: rebased here...
    assert p.delay_s(0.3, 1.0) == pytest.approx(0.1)  # ...so the debt is dropped


def test_a_reset_or_a_clock_jump_starts_afresh() -> None:
    p = AckPacer(max_ahead_s=1.0)
    p.delay_s(5.0, 0.0)
    assert p.delay_s(50.0, 0.0) == 0.0  # a jump ahead never stalls the simulator
    assert p.delay_s(1.0, 0.0) == 0.0  # a sim reset (time went back) rebases
    assert p.delay_s(1.2, 0.0) == pytest.approx(0.2)
    p.reset()
    assert p.delay_s(1.5, 0.0) == 0.0


def test_bad_bounds_are_refused() -> None:
    with pytest.raises(ValueError, match="max_behind_s"):
        AckPacer(max_behind_s=0.0)
