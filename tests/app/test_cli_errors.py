"""What a new user types wrong, run as they would run it (the ``i2s-flight`` console script
in a child process): exit 2, one line on stderr naming the option, the value and the
expected form, no traceback, nothing created.

Nothing here opens a MAVLink socket: every case is refused before the run folder is made.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from i2s_flight.autopilot.url import SCHEMES, parse_url

MISSION = """\
name: cli_errors
{vehicle}foresight: {{backend: oracle}}
camera: {{width: 64, height: 64}}
steps:
  - skill: takeoff
    alt_m: 1.0
  - skill: land
"""


def i2s_flight(*args: str, cwd: Path, env: dict[str, str] | None = None) -> tuple[int, str]:
    """Run the console script (as installed by ``pip install -e .``); (exit code, stderr)."""
    script = Path(sys.executable).with_name("i2s-flight")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "i2s_flight.app.cli"]
    proc = subprocess.run(
        [*cmd, *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
        env={**os.environ, "COLUMNS": "80", **(env or {})},
    )
    return proc.returncode, proc.stderr


def one_line(stderr: str) -> str:
    """The single line the error must be, with no traceback around it."""
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


def mission_file(tmp_path: Path, connection: str | None = None) -> Path:
    vehicle = "" if connection is None else f"vehicle: {{connection: '{connection}'}}\n"
    path = tmp_path / "m.yaml"
    path.write_text(MISSION.format(vehicle=vehicle))
    return path


# --connect value -> what the line must say after "--connect 'VALUE': "
BAD_CONNECT = {
    "foo://bar": "unknown scheme 'foo'; expected scheme://address with scheme udpin, udpout, "
    "tcp, tcpout, tcpin, serial (e.g. udpin://0.0.0.0:14540",
    "127.0.0.1:14540": "missing the scheme; write udpin://127.0.0.1:14540 to listen (the "
    "autopilot talks first) or udpout://127.0.0.1:14540 to send",
    "tcp:127.0.0.1": "pymavlink style without HOST:PORT; expected tcp:HOST:PORT",
    "udp://:14540": "plain udp:// is deprecated and ambiguous; write udpin://0.0.0.0:PORT",
    "udpin://0.0.0.0": "expected udpin://HOST:PORT, got no ':PORT'",
    "udpout://127.0.0.1:70000": "port 70000 outside 1..65535",
    "udpout://127.0.0.1:0": "port 0 outside 1..65535",
    "tcpout://127.0.0.1:port": "port 'port' is not a number",
    "serial:///dev/no-such-tty:57600": "serial port /dev/no-such-tty: No such file or directory; "
    "expected a device such as serial:///dev/ttyACM0:921600",
}


@pytest.mark.parametrize("value", list(BAD_CONNECT))
def test_a_bad_connect_value_is_one_line_exit_2_and_no_run_folder(
    tmp_path: Path, value: str
) -> None:
    code, stderr = i2s_flight(
        "mission", str(mission_file(tmp_path)), "--connect", value, "--no-live", cwd=tmp_path
    )
    line = one_line(stderr)
    assert code == 2, stderr
    assert line.startswith(f"invalid mission or option: --connect {value!r}: {BAD_CONNECT[value]}")
    assert not (tmp_path / "runs").exists()  # refused before the run folder is made
    assert list(tmp_path.iterdir()) == [tmp_path / "m.yaml"]


def test_a_serial_path_that_is_not_a_device_is_refused(tmp_path: Path) -> None:
    not_a_device = tmp_path / "ttyFAKE"
    not_a_device.write_text("")
    value = f"serial://{not_a_device}:921600"
    code, stderr = i2s_flight(
        "mission", str(mission_file(tmp_path)), "--connect", value, "--no-live", cwd=tmp_path
    )
    assert code == 2, stderr
    assert one_line(stderr) == (
        f"invalid mission or option: --connect {value!r}: {not_a_device} is not a serial "
        f"device (not a character device); expected e.g. serial:///dev/ttyACM0:921600"
    )
    assert not (tmp_path / "runs").exists()


def test_a_bad_yaml_connection_names_the_same_schemes_the_parser_takes(tmp_path: Path) -> None:
    path = mission_file(tmp_path, connection="foo://bar")
    code, stderr = i2s_flight("mission", str(path), "--no-live", cwd=tmp_path)
    assert code == 2, stderr
    assert "Traceback" not in stderr
    text = re.sub(r"\s+", " ", stderr)
    assert (
        f"{path}:2: vehicle.connection: expected 'sitl' or scheme://address; got 'foo://bar'"
        in (text)
    ), text
    listed = re.search(r"with scheme ([a-z, ]+) \(e\.g\.", text)
    assert listed, text
    schemes = listed.group(1).split(", ")
    assert schemes == list(SCHEMES)
    for scheme in schemes:  # each one named is one the parser (and so the CLI) accepts
        parse_url(f"{scheme}://127.0.0.1:5760" if scheme != "serial" else "serial:///dev/ttyS0")
    assert not (tmp_path / "runs").exists()


def test_a_yaml_serial_port_that_is_not_there_is_refused_before_the_run_folder(
    tmp_path: Path,
) -> None:
    path = mission_file(tmp_path, connection="serial:///dev/no-such-tty:921600")
    code, stderr = i2s_flight("mission", str(path), "--no-live", cwd=tmp_path)
    assert code == 2, stderr
    assert one_line(stderr).startswith(
        "invalid mission or option: vehicle.connection 'serial:///dev/no-such-tty:921600': "
        "serial port /dev/no-such-tty: No such file or directory"
    )
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (
            ["--seed", "abc"],
            "i2s-flight mission: Invalid value for '--seed': Input should be a valid integer, "
            "unable to parse string as an integer (got 'abc'); see i2s-flight mission --help",
        ),
        (
            ["--sitl-autopilot=inav"],
            "i2s-flight mission: Invalid value for '--sitl-autopilot': Value error, 'inav' is not "
            "one of 'px4', 'ardupilot'; see i2s-flight mission --help",
        ),
        (
            ["--world", "moon"],
            "invalid mission or option: --world: unknown 'moon'; known: plain, door, door-easy",
        ),
    ],
)
def test_a_bad_option_value_is_one_line_naming_option_and_value(
    tmp_path: Path, args: list[str], line: str
) -> None:
    code, stderr = i2s_flight("mission", str(mission_file(tmp_path)), *args, cwd=tmp_path)
    assert code == 2, stderr
    assert one_line(stderr) == line
    assert not (tmp_path / "runs").exists()


def test_an_unknown_option_and_command_are_one_line(tmp_path: Path) -> None:
    code, stderr = i2s_flight("mission", str(mission_file(tmp_path)), "--bogus", cwd=tmp_path)
    assert code == 2 and one_line(stderr).startswith(
        "i2s-flight mission: No such option: --bogus"
    ), stderr
    code, stderr = i2s_flight("missio", cwd=tmp_path)
    assert code == 2 and one_line(stderr) == (
        "i2s-flight: No such command 'missio'. Did you mean 'mission'?; see i2s-flight --help"
    ), stderr
    # The control: a good command line still runs (help on stdout, exit 0).
    script = Path(sys.executable).with_name("i2s-flight")
    proc = subprocess.run([str(script), "mission", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "--connect" in proc.stdout, proc.stderr


# --- a missing optional extra ------------------------------------------------------------
# The package is made absent the way Python spells it (None in sys.modules: its import
# raises ModuleNotFoundError, as when it is not installed); the CLI then runs as usual.
WITHOUT = "import sys; sys.modules[{module!r}] = None; from i2s_flight.app.cli import main; main({argv!r})"


def without(module: str, argv: list[str], cwd: Path) -> tuple[int, str]:
    proc = subprocess.run(
        [sys.executable, "-c", WITHOUT.format(module=module, argv=argv)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )
    return proc.returncode, proc.stderr


@pytest.fixture(scope="module")
def tiny_door_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data") / "door"
    code, stderr = i2s_flight(
        "dataset", "door", "--out", str(out), "--episodes", "1", "--frames", "2", "--size", "32",
        cwd=out.parent,
    )  # fmt: skip
    assert code == 0, stderr
    return out


def test_train_foresight_without_diffusers_names_the_ml_extra(
    tmp_path: Path, tiny_door_dataset: Path
) -> None:
    argv = ["train-foresight", "--data", str(tiny_door_dataset), "--out", str(tmp_path / "o")]
    code, stderr = without("diffusers", [*argv, "--steps", "1", "--size", "32"], tmp_path)
    assert code == 2, stderr
    assert one_line_after_logs(stderr) == (
        "i2s-flight train-foresight: diffusers is not installed; it comes with the ml extra: "
        "pip install -e '.[ml]' (torch first, the CPU or CUDA build you want: see the README)"
    )


@pytest.mark.parametrize(
    ("module", "argv", "line"),
    [
        (
            "torch",
            ["train-foresight", "--kind", "warp", "--data", "d", "--out", "o"],
            "i2s-flight train-foresight: torch is not installed; it comes with the ml extra: "
            "pip install -e '.[ml]' (torch first, the CPU or CUDA build you want: see the README)",
        ),
        (
            "pybullet",
            ["sitl", "--instance", "160"],
            "i2s-flight sitl: pybullet is not installed; it comes with the sim extra: "
            "pip install -e '.[sim]'",
        ),
    ],
)
def test_a_missing_extra_is_one_line_naming_it(
    tmp_path: Path, module: str, argv: list[str], line: str
) -> None:
    code, stderr = without(module, argv, tmp_path)
    assert code == 2, stderr
    assert one_line_after_logs(stderr) == line


def one_line_after_logs(stderr: str) -> str:
    """The error line, past the INFO lines of the steps that ran before it."""
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip() and " INFO " not in ln]
    lines = [ln for ln in lines if not ln.startswith("pybullet build time")]
    assert len(lines) == 1, stderr
    return lines[0]


ARM_EXPECTED = (
    "expected 'sim' (start the simulated agent) or the agent's Zenoh endpoint tcp/HOST:PORT "
    "or tls/HOST:PORT (e.g. tcp/127.0.0.1:7447)"
)


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        ("foo://bar", ARM_EXPECTED),
        ("udpin://0.0.0.0:14540", ARM_EXPECTED),  # a drone's URL on an arm mission
        ("tcp/127.0.0.1:99999", f"port 99999 outside 1..65535; {ARM_EXPECTED}"),
    ],
)
def test_an_arm_missions_bad_connect_is_one_line_exit_2_and_no_run_folder(
    tmp_path: Path, value: str, reason: str
) -> None:
    from mission_skills.schema import MISSIONS_DIR

    path = MISSIONS_DIR / "reach_red_cube.yaml"
    code, stderr = i2s_flight("mission", str(path), "--connect", value, "--no-live", cwd=tmp_path)
    assert code == 2, stderr
    assert one_line(stderr) == f"invalid mission or option: --connect {value!r}: {reason}"
    assert list(tmp_path.iterdir()) == []


def test_training_summary_says_what_its_precision_is_and_serve_points_into_the_run_folder(
    tmp_path: Path, tiny_door_dataset: Path
) -> None:
    """One real (one-step, tiny) training run: its summary line names the mixed precision,
    and serving the run folder instead of its model/ says where the model is."""
    run = tmp_path / "run"
    proc = subprocess.run(
        [
            str(Path(sys.executable).with_name("i2s-flight")), "train-foresight",
            "--data", str(tiny_door_dataset), "--out", str(run), "--config", "tiny",
            "--steps", "1", "--vae-steps", "0", "--size", "32", "--batch-size", "1",
            "--grad-accum", "1", "--checkpoint-every", "0", "--validate-every", "0",
            "--no-progress", "--device", "cpu",
        ],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert re.search(r" s on cpu \(mixed precision: no\), last loss ", proc.stdout), proc.stdout
    code, stderr = i2s_flight("foresight", "serve", "--model", str(run), cwd=tmp_path)
    assert code == 2, stderr
    assert one_line(stderr) == (
        f"foresight serve: --model {run} is a training run folder; its model is "
        f"--model {run / 'model'}"
    )


@pytest.mark.parametrize("command", [("mission",), ("sitl",), ("eval", "door")])
def test_flags_show_no_value_placeholder_in_help(command: tuple[str, ...], tmp_path: Path) -> None:
    """Issue 18, case 5: a flag takes no value, so its help shows none (typer 0.29 showed
    ``<bool>``); options that take one keep theirs."""
    script = Path(sys.executable).with_name("i2s-flight")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "i2s_flight.app.cli"]
    proc = subprocess.run(
        [*cmd, *command, "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**os.environ, "COLUMNS": "120"},
    )
    assert proc.returncode == 0, proc.stderr
    assert "<bool>" not in proc.stdout
    assert "--help" in proc.stdout and re.search(r"<(int|str|path|float|text)>", proc.stdout)


@pytest.mark.parametrize("spread", ["100", "-1"])
def test_door_poses_refuses_a_heading_spread_outside_0_to_90_deg(
    tmp_path: Path, spread: str
) -> None:
    out = tmp_path / "poses"
    code, stderr = i2s_flight(
        "dataset", "door-poses", "--out", str(out), "--seeds", "1", "--jitter-deg", spread,
        cwd=tmp_path,
    )  # fmt: skip
    assert code == 2
    line = one_line(stderr)
    assert "--jitter-deg" in line and "0..90" in line, line
    assert not out.exists()
