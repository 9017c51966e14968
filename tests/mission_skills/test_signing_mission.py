"""MAVLink signing in missions: ``vehicle.signing`` names where the key is, never the key;
bad keys and backends that cannot sign stop the mission before anything is sent; and a
mission in the embedded SITL flies signed end to end (both sides hold the key from the
same file; ``-m slow``). Embedded SITL instances 206-209 ($I2S_SITL_INSTANCES).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from i2s_flight.app.cli import app
from i2s_flight.app.flightlog import read_log
from i2s_flight.autopilot.signing import load_key_file, write_key_file
from mission_skills.schema import Mission, MissionError, parse_mission

HEX_KEY = bytes(range(1, 33)).hex()
STEPS = "steps:\n  - skill: takeoff\n    alt_m: 1.0\n  - skill: land\n"
WIDE = {"COLUMNS": "400"}


def _mission(vehicle: str) -> str:
    return f"name: signed\nvehicle:\n{vehicle}camera: {{width: 64, height: 64, fps: 15}}\n{STEPS}"


@pytest.mark.parametrize(
    ("vehicle", "where"),
    [
        (f"  signing: {{key: {HEX_KEY}}}\n", "m.yaml:3: vehicle.signing.key:"),
        (f"  signing:\n    secret_key: '{HEX_KEY}'\n", "m.yaml:4: vehicle.signing.secret_key:"),
        (f"  mavlink_key: {HEX_KEY}\n", "m.yaml:3: vehicle.mavlink_key:"),
        (
            f"  signing: {{key_file: {HEX_KEY}}}\n",
            "vehicle.signing.key_file: this value looks like",
        ),
        (f"  signing: {{key_env: a{HEX_KEY[1:]}}}\n", "vehicle.signing.key_env: this value looks"),
    ],
    ids=["key", "secret_key", "vehicle-level", "key-as-file", "key-as-env"],
)
def test_a_key_in_clear_is_refused_naming_the_field_and_why(vehicle: str, where: str) -> None:
    with pytest.raises(MissionError) as e:
        parse_mission(_mission(vehicle), "m.yaml")
    text = str(e.value)
    assert where in text and "must never be written in a mission" in text, text
    assert HEX_KEY[8:] not in text  # the error does not echo the key


def test_signing_needs_exactly_one_source() -> None:
    for vehicle in ("  signing: {}\n", "  signing: {key_file: k, key_env: K}\n"):
        with pytest.raises(MissionError, match="exactly one"):
            parse_mission(_mission(vehicle), "m.yaml")
    m = parse_mission(_mission("  signing: {key_env: I2S_MAVLINK_KEY, link_id: 4}\n"), "m.yaml")
    assert isinstance(m, Mission) and m.vehicle.signing is not None
    assert m.vehicle.signing.link_id == 4


def _run(tmp_path: Path, text: str, *args: str) -> tuple[int, str]:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    result = CliRunner().invoke(
        app,
        ["mission", str(path), "--no-live", "--no-plots", "--out", str(tmp_path / "runs")]
        + list(args),
        env=WIDE,
    )
    return result.exit_code, re.sub(r"\s+", " ", result.output)


def test_a_key_file_others_can_read_stops_the_mission_before_sending(tmp_path: Path) -> None:
    key = tmp_path / "k.hex"
    write_key_file(key)
    os.chmod(key, 0o644)
    code, out = _run(
        tmp_path, _mission("  connection: udpout://127.0.0.1:14746\n  signing: {key_file: k.hex}\n")
    )
    assert code == 2, out
    assert f"{key}: mode 0644" in out, out
    assert not (tmp_path / "runs").exists()  # refused before a run folder, a socket, a SITL


def test_the_mavsdk_backend_with_signing_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    write_key_file(tmp_path / "k.hex")
    code, out = _run(
        tmp_path,
        _mission(
            "  connection: udpout://127.0.0.1:14746\n  autopilot: mavsdk\n  signing: {key_file: k.hex}\n"
        ),
    )
    assert code == 2 and "use `autopilot: mavlink`" in out, out


def test_the_embedded_sitl_gets_the_key_file_never_the_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from i2s_flight.app.embedded_sitl import EmbeddedSitl, SitlOptions

    monkeypatch.setenv("I2S_SITL_INSTANCES", "206-209")
    key = write_key_file(tmp_path / "k.hex")
    opts = SitlOptions(mavlink_key_file=tmp_path / "k.hex", mavlink_key_env="I2S_MAVLINK_KEY")
    cmd = EmbeddedSitl(opts, tmp_path / "judge.json").command()
    assert cmd[cmd.index("--mavlink-key-file") + 1] == str((tmp_path / "k.hex").resolve())
    assert cmd[cmd.index("--mavlink-key-env") + 1] == "I2S_MAVLINK_KEY"
    assert key.secret.hex() not in " ".join(cmd)


@pytest.mark.slow  # ~12 s (a SITL process, Zenoh, a flight): beyond this file's budget
def test_a_mission_in_the_embedded_sitl_flies_signed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """takeoff and land with ``signing: {key_file: ...}``: the SITL (its own process) reads
    the same file and refuses anything unsigned, so a flown mission was signed both ways."""
    monkeypatch.setenv("I2S_SITL_INSTANCES", "206-209")
    key = write_key_file(tmp_path / "k.hex")
    code, out = _run(tmp_path, _mission("  connection: sitl\n  signing: {key_file: k.hex}\n"))
    (run,) = list((tmp_path / "runs").iterdir())
    summary = json.loads((run / "summary.json").read_text())
    # Exit 1 only because the door was not crossed (no servo step); every step succeeded.
    assert summary["ok"] is True and code == 1, (summary, out)
    assert [s["skill"] for s in summary["report"]["steps"]] == ["takeoff", "land"]
    events = read_log(run / "flight.jsonl", kinds=["event"])
    connected = [r for r in events if r.get("message") == "connected"]
    assert connected and connected[0]["signing"] == key.fingerprint
    assert load_key_file(tmp_path / "k.hex").secret == key.secret
