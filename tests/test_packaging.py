"""The packaging a fresh clone meets: pyproject's license in the SPDX form (the TOML table
is deprecated and refused by setuptools from February 2027) and a .gitignore that keeps
the README's data and model folders out of git but the shipped model in."""

from __future__ import annotations

import subprocess
import warnings
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_license_is_an_spdx_string_and_setuptools_reads_it_without_a_warning() -> None:
    tomllib = pytest.importorskip("tomllib")
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["license"] == "MIT"
    assert "setuptools>=77" in pyproject["build-system"]["requires"]  # SPDX needs >= 77
    from setuptools.config.pyprojecttoml import apply_configuration
    from setuptools.dist import Distribution

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the table form warns here (a deprecation)
        dist = apply_configuration(Distribution(), ROOT / "pyproject.toml")
    assert dist.metadata.license_expression == "MIT"
    # What pip installed says the same (make install built it from this pyproject).
    assert metadata.metadata("i2s-flight").get("License-Expression") == "MIT"


def _ignored(*paths: str) -> set[str]:
    proc = subprocess.run(
        ["git", "check-ignore", "--no-index", *paths],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode in (0, 1), proc.stderr
    return set(proc.stdout.split())


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="not a git checkout")
def test_gitignore_keeps_data_and_trained_models_out_but_the_shipped_model_in() -> None:
    shipped = subprocess.run(
        ["git", "ls-files", "models"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    assert "models/door_cross/model.safetensors" in shipped
    readme = ["data/door/manifest.json", "data/door-poses/x.npz", "models/door/model/config.json"]
    kept = [*shipped, "models/door_cross/new_file.json", "mission_skills/data/x.yaml"]
    assert _ignored(*readme, *kept) == set(readme)
