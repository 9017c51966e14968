"""The README says what the code does: the seed `make fly` flies, the skills a mission can
name, which command takes `--wall-clock`, how to pick torch's build."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_seed_make_fly_flies_is_the_one_the_readme_names() -> None:
    seed = re.search(r"^SEED\s*\?=\s*(\d+)", (ROOT / "Makefile").read_text(), re.M)
    assert seed, "Makefile: SEED"
    fly_block = README.split("## Fly a mission", 1)[1].split("```", 2)[1]
    assert f"--seed {seed.group(1)}  # what make fly flies" in fly_block
    assert f"(seed {seed.group(1)})" in README.split("## Quick start", 1)[1].split("```", 2)[1]


def test_the_skill_list_names_every_registered_skill() -> None:
    import mission_skills.schema  # noqa: F401  (registers the skills)
    from mission_skills.skill import SKILLS

    listed = README.split("Skills: ", 1)[1].split("\n\n", 1)[0]
    named = set(re.findall(r"`([a-z_]+)`", listed))
    assert set(SKILLS.names()) <= named, set(SKILLS.names()) - named
    assert {"pose_diffusion", "grasp"} <= named


def _help(*command: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-m", "i2s_flight.app.cli", *command, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "COLUMNS": "200"},
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_wall_clock_is_documented_on_eval_door_which_takes_it() -> None:
    assert "--wall-clock" in _help("eval", "door")
    assert "--wall-clock" not in _help("mission")
    for line in README.splitlines():
        if "--wall-clock" in line:
            assert "eval door --wall-clock" in line, line
    assert "eval door --wall-clock" in README


def test_the_readme_says_how_to_pick_torchs_build() -> None:
    text = " ".join(README.split())
    assert "gives the CPU build only where the package index serves the CPU wheel" in text
    assert "--index-url https://download.pytorch.org/whl/cpu" in text
