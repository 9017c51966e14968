"""The progress line a mission prints when not on a terminal (issue 18, case 5)."""

from __future__ import annotations

import io

from rich.console import Console

from i2s_flight.app.flier import Progress


def test_progress_line_says_the_subgoal_budget_and_eps_phi() -> None:
    out = io.StringIO()
    p = Progress(Console(file=out, width=200), enabled=True)  # not a terminal: plain lines
    p(skill="imagine_servo", subgoal=3, subgoals=28, eps_phi=650.0, status="servoing", pe=1234.0)
    line = out.getvalue()
    assert "subgoal=3 of at most 28" in line
    assert "PE=1234 (eps_phi 650)" in line
    p.state.clear()
    assert "subgoal=-  PE=-" in p.line()
    p.state.update(subgoal=2, pe=10.0)
    assert "subgoal=2  PE=10  " in p.line()
