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


def test_the_per_episode_plots_link_their_recordings(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    for seed, size in ((1000000, 2000), (1000001, 0)):  # the plotted scene, and another
        run = tmp_path / "runs" / f"run{seed}"
        run.mkdir(parents=True)
        (run / "flight.jsonl").write_text("")
        if size:
            (run / "flight.rrd").write_bytes(b"x" * size)
        rec = folder / "episodes" / "oracle" / f"{seed}.json"
        rec.parent.mkdir(parents=True, exist_ok=True)
        rec.write_text(json.dumps({"run_dir": str(run)}))
    page = tmp_path / "docs" / "results.md"
    write_results_doc([folder], page)
    text = page.read_text()
    link = "results/door-heldout/recordings/oracle_1000000.rrd"
    assert "Recordings of scene 1000000" in text and f"[oracle/1000000]({link})" in text
    assert "`i2s-flight view door-heldout --episode oracle/1000000`" in text
    assert (page.parent / link).read_bytes() == b"x" * 2000
    assert "scene 1000001" not in text  # not a plotted scene (and it kept no recording)


def test_a_folder_without_results_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no table.md"):
        write_results_doc([tmp_path], tmp_path / "r.md")


def test_method_options_come_back_as_command_arguments() -> None:
    from evaluation.results_doc import _command_methods

    assert _command_methods(["oracle", "ip2p:m/model (image_guidance=1.5, steps=50)"]) == (
        "oracle,ip2p:m/model",
        " --method-option ip2p.image_guidance=1.5 --method-option ip2p.steps=50",
    )


def test_the_world_shows_in_the_command_and_kept_sections_come_over(tmp_path: Path) -> None:
    old = _folder(tmp_path)  # an identity without "world": flown before start poses
    page = tmp_path / "docs" / "results.md"
    write_results_doc([old], page)
    assert "--size 128 --world door-easy --out door-heldout" in page.read_text()
    new = tmp_path / "paper"
    new.mkdir()
    recs = [EpisodeRecord("cam-axis", 1000000, False, "collision", 1, None, 1)]
    ident = {"task": "door", "size": 128, "world": "door", "methods": {"cam-axis": "cam-axis"}}
    (new / "eval.json").write_text(json.dumps({"identity": ident}))
    write_results(new, recs, {"cam-axis": "cam-axis"}, [1000000])
    old_section = page.read_text().split("## door-heldout", 1)[1]
    write_results_doc([new], page, keep=["door-heldout"])
    text = page.read_text()
    assert "--methods cam-axis --size 128 --out paper" in text  # the default world: no flag
    assert (
        text.index("## paper")
        < text.index("## Earlier sections, kept")
        < text.index("## door-heldout")
    )
    assert text.split("## door-heldout", 1)[1].strip() == old_section.strip()
    with pytest.raises(ValueError, match="no section nowhere"):
        write_results_doc([new], page, keep=["nowhere"])


def test_a_folder_flown_with_another_mission_text_says_so(tmp_path: Path) -> None:
    from evaluation.results_doc import MISSIONS_DIR

    shipped = MISSIONS_DIR / "door_cross.yaml"
    page = tmp_path / "docs" / "results.md"
    for name, text, expect in (
        ("today", shipped.read_text(), False),
        ("earlier", shipped.read_text().replace("step_scale: 0.5", "step_scale: 1.0"), True),
    ):
        out = tmp_path / name
        out.mkdir()
        ident = {
            "task": "door",
            "world": "door",
            "mission": f"/elsewhere/{shipped.name}",
            "mission_text": text,
            "methods": {"oracle": "oracle"},
        }
        (out / "eval.json").write_text(json.dumps({"identity": ident}))
        write_results(
            out,
            [EpisodeRecord("oracle", 1000000, True, "crossed", 0, 40.0, 3)],
            {"oracle": "oracle"},
            [1000000],
        )
        write_results_doc([out], page)
        assert ("Flown with an earlier text of `door_cross.yaml`" in page.read_text()) == expect
