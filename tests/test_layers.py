"""The layers hold: ``lint-imports`` passes on pyproject.toml's contracts, and can fail.

The contracts ([tool.importlinter] in pyproject.toml, docs/architecture.md) say which floor
may import which: the core no MAVLink, PyBullet, Zenoh, simulator or app; the simulators
no app; nothing the tests. ``make lint`` runs the same command.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"


def lint_imports(*args: str) -> subprocess.CompletedProcess[str]:
    assert LINT_IMPORTS.exists(), f"{LINT_IMPORTS}: missing (the dev extra installs it)"
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )


def test_the_layers_contracts_are_kept() -> None:
    res = lint_imports()
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout, res.stdout


def test_the_check_can_fail(tmp_path: Path) -> None:
    # A contract the code breaks on purpose: the flows compute with numpy.
    config = tmp_path / "broken.ini"
    config.write_text(
        "[importlinter]\n"
        "root_package = i2s_flight\n"
        "include_external_packages = True\n"
        "\n"
        "[importlinter:contract:flow-no-numpy]\n"
        "name = flow imports no numpy\n"
        "type = forbidden\n"
        "source_modules = i2s_flight.flow\n"
        "forbidden_modules = numpy\n"
    )
    res = lint_imports(str(config))  # the config file: positional (--config is deprecated)
    assert res.returncode != 0, res.stdout + res.stderr
    # Broken for the reason given, not for a config error.
    assert "flow imports no numpy BROKEN" in res.stdout, res.stdout
    assert "i2s_flight.flow." in res.stdout and "-> numpy" in res.stdout, res.stdout
