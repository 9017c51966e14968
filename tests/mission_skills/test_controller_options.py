"""A step's controller and its options are checked at load, each problem at its
file:line, from the controller's own signature (not a copied list of options)."""

from __future__ import annotations

import textwrap

import pytest

from i2s_flight.servo.base import CONTROLLERS
from mission_skills.schema import ImagineServo, MissionError, parse_mission
from mission_skills.schema_options import CONTROLLER_RUNTIME_ARGUMENTS, options_model

HEAD = """\
name: t
foresight: {backend: oracle}
steps:
  - skill: takeoff
  - skill: imagine_servo
    prompt: go
"""


def _issues(body: str) -> list[str]:
    with pytest.raises(MissionError) as e:
        parse_mission(
            HEAD + textwrap.indent(textwrap.dedent(body), "    ") + "  - skill: land\n", "m.yaml"
        )
    return list(e.value.issues)


def test_good_options_load_and_reach_the_controller_unchanged() -> None:
    m = parse_mission(
        HEAD + "    controller_options: {iterations: 1, betas: [0.9, 0.99], depth: 'true'}\n"
        "  - skill: land\n"
    )
    step = m.steps[1]
    assert isinstance(step, ImagineServo)
    assert step.controller_options == {"iterations": 1, "betas": [0.9, 0.99], "depth": "true"}
    CONTROLLERS.create("rtvs", dof="multirotor4", seed=0, **step.controller_options)


def test_a_bad_option_is_refused_at_its_line_naming_the_controllers_options() -> None:
    issues = _issues(
        """\
        controller: rtvs
        controller_options:
          iterations: 1.5
          betaz: [0.9, 0.99]
          betas: [0.9, 0.99, 0.5]
        """
    )
    assert issues[0] == (
        "m.yaml:9: steps[1].imagine_servo.controller_options.iterations: "
        "expected an integer, got 1.5 (float)"
    )
    assert issues[1].startswith(
        "m.yaml:10: steps[1].imagine_servo.controller_options.betaz: not an option of "
        "controller 'rtvs' (its options: horizon, adaptive_horizon,"
    )
    assert issues[2].startswith("m.yaml:11: steps[1].imagine_servo.controller_options.betas: ")
    assert len(issues) == 3


def test_an_unknown_controller_is_refused_at_load() -> None:
    (msg,) = _issues("controller: nosuch\n")
    assert msg == (
        "m.yaml:7: steps[1].imagine_servo.controller: unknown 'nosuch'; "
        f"known: {', '.join(CONTROLLERS.names())}"
    )


def test_the_options_are_the_factorys_parameters() -> None:
    import inspect

    for name in CONTROLLERS.names():
        factory = CONTROLLERS.factory(name)
        assert factory is not None
        params = inspect.signature(factory).parameters
        named = {
            p
            for p, v in params.items()
            if v.kind is v.KEYWORD_ONLY or v.kind is v.POSITIONAL_OR_KEYWORD
        }
        model = options_model(name, factory, CONTROLLER_RUNTIME_ARGUMENTS)
        assert set(model.model_fields) == named - {"dof", "seed"}


def test_foresight_options_are_checked_at_load_against_the_backends_signature() -> None:
    body = "steps:\n  - skill: takeoff\n  - skill: land\n"
    parse_mission(  # a good one, with the skill's own timeout_s, loads
        "name: t\nforesight: {backend: warp, options: {model_dir: m, arrive_m: 0.1, timeout_s: 9}}\n"
        + body
    )
    with pytest.raises(MissionError) as e:
        parse_mission(
            "name: t\nforesight:\n  backend: warp\n  options:\n    model_dir: 3\n    arrive: 1\n"
            + body,
            "m.yaml",
        )
    assert list(e.value.issues) == [
        "m.yaml:5: foresight.options.model_dir: expected str | Path, got 3 (int)",
        "m.yaml:6: foresight.options.arrive: not an option of foresight 'warp' (its options: "
        "model_dir, arrive_m, arrive_deg, arrive_wall_m, step_scale, torch_threads)",
    ]
    with pytest.raises(MissionError) as e:
        parse_mission("name: t\nforesight: {backend: nope}\n" + body, "m.yaml")
    assert str(e.value).startswith("m.yaml:2: foresight.backend: unknown 'nope'; known: ")
    # A required parameter may come from the app's builder (final-image's goal in the
    # simulator); the oracle and the remote take their builders' options (**options).
    parse_mission("name: t\nforesight: {backend: final-image}\n" + body)
    parse_mission("name: t\nforesight: {backend: remote, options: {endpoint: tcp/h:1}}\n" + body)
