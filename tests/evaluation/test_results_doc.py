"""docs/results.md is generated from results folders, the same way every time."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evaluation.episodes import EpisodeRecord
from evaluation.report import write_results
from evaluation.results_doc import write_results_doc


def _folder(root: Path) -> Path:
    out = root / "door-heldout"
    out.mkdir()
    recs = [
        EpisodeRecord("oracle", 1000000, True, "crossed", 0, 41.0, 5, pe_per_step=[900.0, 500.0]),
        EpisodeRecord("oracle", 1000001, False, "collision", 1, None, 3, pe_per_step=[800.0]),
    ]
    ident = {"task": "door", "size": 128, "methods": {"oracle": "oracle"}}
    (out / "eval.json").write_text(json.dumps({"identity": ident}))
    write_results(out, recs, {"oracle": "oracle"}, [1000000, 1000001])
    return out


def test_page_from_a_results_folder(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    page = tmp_path / "docs" / "results.md"
    write_results_doc([folder], page)
    text = page.read_text()
    assert "i2s-flight eval door --seeds 1000000-1000001 --methods oracle --size 128" in text
    assert "| oracle | 1/2 (50%) |" in text
    assert "![success_by_method](results/door-heldout/success_by_method.png)" in text
    assert (tmp_path / "docs/results/door-heldout/success_by_method.png").stat().st_size > 1000
    write_results_doc([folder], page)
    assert page.read_text() == text  # regenerating changes nothing


def test_a_folder_without_results_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no table.md"):
        write_results_doc([tmp_path], tmp_path / "r.md")


def test_method_options_come_back_as_command_arguments() -> None:
    from evaluation.results_doc import _command_methods

    assert _command_methods(["oracle", "ip2p:m/model (image_guidance=1.5, steps=50)"]) == (
        "oracle,ip2p:m/model",
        " --method-option ip2p.image_guidance=1.5 --method-option ip2p.steps=50",
    )
