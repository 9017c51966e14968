"""benchmarks/warp_quality.py on a real rendered held-out set: the shipped door model
against an untrained one of its config, overall and on the near-wall and big-turn views."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "models" / "door_cross"


@pytest.fixture(scope="module")
def held_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sitl.dataset_door_poses import DoorPosesConfig, generate_door_poses

    out = tmp_path_factory.mktemp("poses") / "eval"
    cfg = DoorPosesConfig(seeds=1, seed_start=1_000_003, samples=30, size=64)
    generate_door_poses(out, cfg, progress=lambda s: None)
    return out


def test_the_shipped_model_beats_an_untrained_one_where_flights_went_wrong(
    held_out: Path, tmp_path: Path
) -> None:
    import dataclasses

    from benchmarks.warp_quality import measure
    from i2s_flight.foresight.warp_model import WarpNet, load_warp_model, save_warp_model

    cfg = dataclasses.replace(load_warp_model(SHIPPED).config, trained={})
    untrained = save_warp_model(WarpNet(cfg), tmp_path / "untrained")
    shipped, random = measure(SHIPPED, held_out), measure(untrained, held_out)
    assert shipped["pairs"] == 30 and shipped["near_wall_views"] >= 1
    assert shipped["big_turn_views"] >= 1
    for key in ("of_copy", "near_wall_distance_err_m", "big_turn_err_deg", "err_translation_m"):
        assert math.isfinite(shipped[key]) and shipped[key] < random[key], key
    assert shipped["of_copy"] < 1.0  # better than copying the view


def test_the_script_prints_one_table_and_refuses_a_missing_folder(held_out: Path) -> None:
    run = [sys.executable, str(ROOT / "benchmarks" / "warp_quality.py")]
    env = {**os.environ, "COLUMNS": "250"}  # one line per row
    ok = subprocess.run(
        [*run, "--data", str(held_out)], capture_output=True, text=True, cwd=ROOT, env=env
    )
    assert ok.returncode == 0, ok.stderr
    assert "near: wall err m" in ok.stdout
    assert [line for line in ok.stdout.splitlines() if "door_cross" in line]
    bad = subprocess.run(
        [*run, "--data", str(held_out / "nope")], capture_output=True, text=True, cwd=ROOT
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "not found" in bad.stderr
