"""Mission YAML validation: every error names file:line, the field and the value."""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import pytest

from i2s_flight.frames import CameraMount
from i2s_flight.safety import SafetyLimits
from mission_skills.schema import (
    MISSIONS_DIR,
    SKILLS,
    Align,
    Forward,
    Goto,
    ImagineServo,
    Land,
    Mission,
    MissionError,
    SafetyOverrides,
    Takeoff,
    load_mission,
    parse_mission,
    shipped_mission,
)

HEADER = """\
name: test
foresight:
  backend: oracle
steps:
"""


def write(tmp_path: Path, body: str, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


def errors_of(path: Path) -> list[str]:
    with pytest.raises(MissionError) as err:
        load_mission(path)
    assert str(err.value) == "\n".join(err.value.issues)
    return list(err.value.issues)


def test_shipped_door_cross_validates() -> None:
    m = load_mission(shipped_mission("door_cross"))
    assert m.name == "door_cross"
    skills = [s.skill for s in m.steps]
    assert skills == ["takeoff", "hold", "imagine_servo", "align", "forward", "land"]
    takeoff, servo, align, fwd = m.steps[0], m.steps[2], m.steps[3], m.steps[4]
    assert isinstance(takeoff, Takeoff) and takeoff.alt_m == pytest.approx(1.2)
    assert isinstance(servo, ImagineServo)
    assert servo.prompt == "cross the door"
    assert servo.eps_phi == 650 and servo.subgoal_budget == 28
    assert isinstance(align, Align) and align.prompt == servo.prompt
    assert isinstance(fwd, Forward) and (fwd.distance_m, fwd.speed_m_s) == (2.0, 0.5)
    assert isinstance(m.limits, SafetyLimits) and m.limits.max_alt_m == 3.0
    assert m.foresight is not None and m.foresight.backend == "warp"  # the shipped model
    assert m.foresight.options["model_dir"] == "models/door_cross"
    assert isinstance(m.camera.mount.mount(), CameraMount)
    assert m.where(("steps", 4, "forward", "speed_m_s")).endswith("door_cross.yaml:120")


def test_every_shipped_mission_validates() -> None:
    paths = sorted(MISSIONS_DIR.glob("*.yaml"))
    assert paths
    for p in paths:
        load_mission(p)


def test_the_error_example_in_door_cross_comments_is_true(tmp_path: Path) -> None:
    text = shipped_mission("door_cross").read_text()
    lines = text.splitlines()
    # The comment at the top promises this exact message for a negative forward speed.
    assert "#   door_cross.yaml:120: steps[4].forward.speed_m_s: must be > 0, got -1.0" in lines
    assert lines[119].strip() == "speed_m_s: 0.5"
    lines[119] = lines[119].replace("0.5", "-1.0")
    path = tmp_path / "door_cross.yaml"
    path.write_text("\n".join(lines) + "\n")
    assert errors_of(path) == [f"{path}:120: steps[4].forward.speed_m_s: must be > 0, got -1.0"]


def test_unknown_skill_lists_known_ones(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        HEADER
        + """\
          - skill: takeoff
          - skill: backflip
            height_m: 3
          - skill: land
        """,
    )
    (msg,) = errors_of(p)
    assert msg.startswith(f"{p}:6: steps[1]: unknown skill 'backflip'; known skills: ")
    for name in SKILLS:
        assert name in msg


def test_wrong_type_names_field_and_value(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        HEADER
        + """\
          - skill: takeoff
          - skill: hold
            duration_s: "2"
          - skill: imagine_servo
            prompt: go
            subgoal_budget: 2.5
          - skill: land
        """,
    )
    assert errors_of(p) == [
        f"{p}:7: steps[1].hold.duration_s: expected a number, got '2' (str)",
        f"{p}:10: steps[2].imagine_servo.subgoal_budget: expected an integer, got 2.5 (float)",
    ]


def test_negative_speed(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        HEADER
        + """\
          - skill: takeoff
          - skill: forward
            distance_m: 2.0
            speed_m_s: -1.0
          - skill: land
        """,
    )
    assert errors_of(p) == [f"{p}:8: steps[1].forward.speed_m_s: must be > 0, got -1.0"]


def test_missing_and_blank_prompt(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        HEADER
        + """\
          - skill: takeoff
          - skill: imagine_servo
            eps_phi: 650
          - skill: imagine_servo
            prompt: "   "
          - skill: land
        """,
    )
    assert errors_of(p) == [
        f"{p}:6: steps[1].imagine_servo.prompt: required field is missing",
        f"{p}:9: steps[2].imagine_servo.prompt: must not be blank, got '   '",
    ]


def test_yaml_syntax_errors_give_file_and_line(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        HEADER
        + """\
          - skill: takeoff
            alt_m: [1.2
          - skill: land
        """,
    )
    (msg,) = errors_of(p)
    assert msg.startswith(f"{p}:7: YAML syntax error: ")
    p2 = write(tmp_path, "name: x\nsteps:\n\t- skill: land\n", "tab.yaml")
    (msg,) = errors_of(p2)
    assert msg.startswith(f"{p2}:3: YAML syntax error: ") and "\\t" in msg


def test_unknown_field_and_duplicate_key(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        HEADER
        + """\
          - skill: takeoff
          - skill: forward
            distance_m: 2.0
            speed_m_s: 0.5
            sped_m_s: 0.7
          - skill: land
        """,
    )
    (msg,) = errors_of(p)
    assert msg == (
        f"{p}:9: steps[1].forward.sped_m_s: unknown field "
        "(allowed: skill, distance_m, speed_m_s, timeout_s)"
    )
    p2 = write(tmp_path, HEADER + "  - skill: takeoff\n    alt_m: 1\n    alt_m: 2\n", "dup.yaml")
    assert errors_of(p2) == [f"{p2}:7: duplicate key 'alt_m' (first at line 6)"]
    p3 = write(
        tmp_path, "name: x\ncolour: red\nsteps: [{skill: takeoff}, {skill: land}]\n", "x.yaml"
    )
    (msg,) = errors_of(p3)
    assert msg.startswith(f"{p3}:2: colour: unknown field (allowed: name, description, vehicle,")


def test_all_errors_reported_in_line_order(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        """\
        name: "has space"
        safety:
          max_speed_xy_m_s: 0
          min_alt_m: .nan
        steps:
          - takeoff
          - {}
          - skill: goto
            north_m: 1
            forward_m: 2
        """,
    )
    errs = errors_of(p)
    assert [e.split(":")[1] for e in errs] == ["1", "3", "4", "6", "7", "10"]
    assert "name: must match" in errs[0] and "'has space'" in errs[0]
    assert "safety.max_speed_xy_m_s: must be > 0, got 0" in errs[1]
    assert "safety.min_alt_m: must be a finite number, got nan" in errs[2]
    assert "steps[0]: a step is a mapping such as '- skill: takeoff', got 'takeoff'" in errs[3]
    assert "steps[1]: a step needs a 'skill:' key" in errs[4]
    assert "steps[2].goto.forward_m: use north_m/east_m/down_m (NED) or" in errs[5]


def test_meaning_checks_against_safety_limits_and_flight_phase(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        """\
        name: x
        safety:
          max_speed_xy_m_s: 0.8
          max_alt_m: 2.0
        steps:
          - skill: hold
            duration_s: 1
          - skill: takeoff
            alt_m: 1.8
          - skill: forward
            distance_m: 1
            speed_m_s: 1.0
          - skill: yaw
            angle_deg: 90
            rate_deg_s: 60
          - skill: imagine_servo
            prompt: cross the door
        """,
    )
    assert errors_of(p) == [
        f"{p}:6: steps[0].hold: hold needs the vehicle in the air: add a takeoff step first",
        f"{p}:9: steps[1].takeoff.alt_m: must lie in the altitude band the governor allows, "
        "[0.8, 1.5] m (safety min_alt_m/max_alt_m minus fence_margin_m), got 1.8",
        f"{p}:12: steps[2].forward.speed_m_s: exceeds safety.max_speed_xy_m_s (0.8), got 1.0",
        f"{p}:15: steps[3].yaw.rate_deg_s: exceeds safety.max_yaw_rate_rad_s (0.8 rad/s = "
        "45.8 deg/s), got 60.0",
        f"{p}:16: steps[4].imagine_servo: needs a 'foresight:' section (backend: ..., "
        "options: ...) in the mission",
        f"{p}:16: steps[4]: the mission ends in the air: add a land or rtl step",
    ]


def test_safety_cross_field_errors_name_the_field(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        """\
        name: x
        safety:
          geofence_radius_m: 5
          fence_margin_m: 6
        steps: [{skill: takeoff}, {skill: land}]
        """,
    )
    assert errors_of(p) == [
        f"{p}:4: safety.fence_margin_m: must be < geofence_radius_m (5.0), got 6.0"
    ]


def test_safety_overrides_mirror_the_governor_limits() -> None:
    assert set(SafetyOverrides.model_fields) == {f.name for f in dataclasses.fields(SafetyLimits)}
    lim = SafetyOverrides(max_speed_xy_m_s=0.3).limits()
    assert lim == dataclasses.replace(SafetyLimits(), max_speed_xy_m_s=0.3)


def test_goto_frames_and_vehicle_connection(tmp_path: Path) -> None:
    m = parse_mission(
        textwrap.dedent(
            """\
            name: g
            vehicle: {connection: "serial:///dev/ttyACM0:921600"}
            steps:
              - skill: takeoff
              - {skill: goto, forward_m: 2, down_m: -0.5}
              - {skill: goto, east_m: -1}
              - skill: rtl
            """
        )
    )
    g1, g2 = m.steps[1], m.steps[2]
    assert isinstance(g1, Goto) and g1.frame == "body_frd" and g1.offset_m == (2.0, 0.0, -0.5)
    assert isinstance(g2, Goto) and g2.frame == "ned" and g2.offset_m == (0.0, -1.0, 0.0)
    assert g2.effective_timeout_s == pytest.approx(2 * 1.0 / 0.5 + 10)
    assert m.vehicle.connection == "serial:///dev/ttyACM0:921600"
    p = write(
        tmp_path,
        "name: v\nvehicle: {connection: '14540'}\nsteps: [{skill: takeoff}, {skill: land}]\n",
    )
    (msg,) = errors_of(p)
    assert msg.startswith(f"{p}:2: vehicle.connection: expected 'sitl' or scheme://address")
    assert "got '14540'" in msg


def test_not_a_mapping_empty_and_missing_file(tmp_path: Path) -> None:
    assert errors_of(write(tmp_path, "- a\n- b\n", "l.yaml"))[0].endswith(
        "l.yaml:1: a mission is a mapping (name:, steps:, ...), got a list"
    )
    assert errors_of(write(tmp_path, "", "e.yaml"))[0].endswith(
        "e.yaml:1: the mission file is empty"
    )
    with pytest.raises(MissionError, match="cannot read the mission file"):
        load_mission(tmp_path / "nope.yaml")
    with pytest.raises(MissionError, match="shipped: .*door_cross"):
        shipped_mission("nope")


def test_model_validate_runs_the_same_checks() -> None:
    with pytest.raises(ValueError, match="ends in the air"):
        Mission.model_validate({"name": "x", "steps": [{"skill": "takeoff"}]})
    m = Mission.model_validate({"name": "x", "steps": [{"skill": "takeoff"}, {"skill": "land"}]})
    assert isinstance(m.steps[1], Land)
    assert m.where(("steps", 1)) == "<mission>"  # no file: no line


def test_the_mission_names_its_sim_world_and_an_unknown_one_is_a_located_error(
    tmp_path: Path,
) -> None:
    steps = "steps:\n  - skill: takeoff\n  - skill: land\n"
    default = load_mission(write(tmp_path, "name: t\n" + steps))
    assert default.sim.world == "door"  # the shipped door mission says nothing
    plain = load_mission(write(tmp_path, "name: t\nsim:\n  world: plain\n" + steps, "p.yaml"))
    assert plain.sim.world == "plain"
    p = write(tmp_path, "name: t\nsim:\n  world: moon\n" + steps, "bad.yaml")
    (issue,) = errors_of(p)
    assert issue.startswith(f"{p}:3: sim.world:"), issue
    assert "'moon'" in issue and "plain" in issue and "door-easy" in issue, issue
