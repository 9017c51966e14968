"""The ``n`` ablation (the paper's Fig. 3b): door success against the number of frames
per training sequence of the foresight model.

When an evaluation holds two or more learned-foresight methods (``ip2p:DIR``) whose
models were trained on datasets with different ``n`` (``i2s-flight dataset door
--frames n``), the report adds a table (one row per ``n``: the models, success with its
95% Wilson interval, time to cross, subgoals) to ``table.md``, an ``ablation_n`` entry to
``results.json`` and ``plots/ablation_n.png`` (success vs ``n``, the oracle as a
reference line). Models with the same ``n`` are pooled into one row (replicates).

A model's ``n`` is read from its folder: ``i2s_model.json`` ->
``extra.training.frames_per_episode`` (written by ``i2s-flight train-foresight``); for a
model trained before that field existed, from the manifest of the dataset it records in
``extra.training.data`` when that folder is still there. (Not from a command-line
option: ``--method-option ip2p.*`` reaches the foresight backend, and a number typed at
eval time is not evidence of what the model was trained on.)
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evaluation.episodes import EpisodeRecord
from evaluation.report import MethodRow, summarise

log = logging.getLogger(__name__)

PLOT_NAME = "ablation_n.png"
#: Methods drawn as horizontal reference lines when they are in the evaluation.
REFERENCE_METHODS = ("oracle",)


class AblationError(ValueError):
    """The ablation cannot be made (the message names the model folder and what is missing)."""


def _ip2p_model_dir(spec: str) -> Path:
    from evaluation.methods import parse_methods

    base = spec.partition(" (")[0]  # "ip2p:DIR (steps=20)" -> "ip2p:DIR"
    try:
        (method,) = parse_methods(base)
    except ValueError as e:
        raise AblationError(f"n ablation: {e}") from None
    return Path(method.foresight_options["model_dir"])


#: Method kinds whose models have an ``n``: kind -> the model folder of a spec.
MODEL_DIR_OF: dict[str, Callable[[str], Path]] = {"ip2p": _ip2p_model_dir}


def model_frames(model_dir: Path) -> int:
    """The ``n`` (frames per training sequence) a model folder was trained with."""
    from i2s_flight.foresight.models import ModelFolderError, read_manifest

    try:
        training = read_manifest(model_dir).extra.get("training") or {}
    except ModelFolderError as e:
        raise AblationError(f"n ablation: {e}") from None
    n = training.get("frames_per_episode")
    source = f"{model_dir}/i2s_model.json extra.training.frames_per_episode"
    if n is None and training.get("data"):
        data = Path(training["data"])
        try:
            n = json.loads((data / "manifest.json").read_text(encoding="utf-8"))[
                "frames_per_episode"
            ]
            source = f"{data}/manifest.json frames_per_episode (the model's recorded dataset)"
        except (OSError, ValueError, KeyError, TypeError):
            n = None
    if n is None:
        raise AblationError(
            f"n ablation: model {str(model_dir)!r} records no training frames per sequence "
            "(i2s_model.json extra.training.frames_per_episode), and its recorded dataset "
            f"({training.get('data') or 'none'}) is not there to read it from; retrain it "
            "with i2s-flight train-foresight, which records it"
        )
    if not (isinstance(n, int) and n >= 2):
        raise AblationError(f"n ablation: {source}: expected an int >= 2, got {n!r}")
    return n


def frames_by_method(specs: dict[str, str]) -> dict[str, int]:
    """``n`` of every learned-foresight method (key -> n); raises :class:`AblationError`
    if one of them has none. Empty when there are fewer than two such methods."""
    kinds = {k: s.partition(":")[0] for k, s in specs.items()}
    learned = {k: s for k, s in specs.items() if kinds[k] in MODEL_DIR_OF}
    if len(learned) < 2:
        return {}
    return {k: model_frames(MODEL_DIR_OF[kinds[k]](s)) for k, s in learned.items()}


@dataclass(frozen=True)
class AblationRow:
    """One ``n``: the pooled episodes of every model trained with it."""

    n: int
    methods: tuple[str, ...]  # specs
    row: MethodRow  # success, CI, time to cross, subgoals of the pooled episodes


@dataclass(frozen=True)
class Ablation:
    rows: list[AblationRow]
    references: list[MethodRow]

    def markdown(self) -> str:
        lines = [
            "Ablation over n, the frames per training sequence (the paper's Fig. 3b):",
            "",
            "| n | models | success | 95% CI | time to cross (s, sim) | subgoals |",
            "|---|--------|---------|--------|------------------------|----------|",
        ]
        for a in self.rows:
            lines.append(f"| {a.n} | {'; '.join(a.methods)} | {_cells(a.row)} |")
        for r in self.references:
            lines.append(f"| - | {r.spec} (reference) | {_cells(r)} |")
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        return {
            "rows": [
                {"n": a.n, "methods": list(a.methods), **a.row.__dict__, "rate": a.row.rate}
                for a in self.rows
            ],
            "references": [{**r.__dict__, "rate": r.rate} for r in self.references],
        }

    def plot(self, folder: Path) -> Path:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        folder.mkdir(parents=True, exist_ok=True)
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ns = [a.n for a in self.rows]
        rates = [a.row.rate for a in self.rows]
        err = [
            [max(0.0, a.row.rate - a.row.ci_low) for a in self.rows],
            [max(0.0, a.row.ci_high - a.row.rate) for a in self.rows],
        ]
        ax.errorbar(ns, rates, yerr=err, marker="o", capsize=4, label="learned foresight")
        for r in self.references:
            line = ax.axhline(r.rate, linestyle="--", color="gray", label=f"{r.spec}")
            ax.axhspan(r.ci_low, r.ci_high, color=line.get_color(), alpha=0.15)
        ax.set_xticks(ns)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("n (frames per training sequence)")
        ax.set_ylabel("success rate (95% CI)")
        ax.set_title("door crossing: success vs n")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = folder / PLOT_NAME
        fig.savefig(path, dpi=120)
        plt.close(fig)
        return path


def _cells(r: MethodRow) -> str:
    t = "-" if r.mean_time_to_cross_s is None else f"{r.mean_time_to_cross_s:.1f}"
    g = "-" if r.mean_subgoals is None else f"{r.mean_subgoals:.1f}"
    return f"{r.successes}/{r.episodes} ({r.rate:.0%}) | {r.ci_low:.2f}-{r.ci_high:.2f} | {t} | {g}"


def n_ablation(
    records: Sequence[EpisodeRecord], specs: dict[str, str], n_of: dict[str, int]
) -> Ablation | None:
    """The ablation of ``records`` given each learned method's ``n`` (``n_of``, from
    :func:`frames_by_method`); None unless they span two or more values of ``n``."""
    present = {r.method for r in records}
    n_of = {k: n for k, n in n_of.items() if k in present}
    groups = sorted(set(n_of.values()))
    if len(groups) < 2:
        return None
    rows = []
    for n in groups:
        keys = [k for k, v in n_of.items() if v == n]
        pooled = [dataclasses.replace(r, method=f"n{n}") for r in records if r.method in keys]
        (row,) = summarise(pooled, {f"n{n}": f"n = {n}"})
        rows.append(AblationRow(n, tuple(specs[k] for k in keys), row))
    refs = summarise(records, {k: specs[k] for k in REFERENCE_METHODS if k in specs})
    return Ablation(rows, refs)


def report_ablation(
    records: Sequence[EpisodeRecord], specs: dict[str, str]
) -> tuple[Ablation | None, str]:
    """(the ablation or None, the Markdown to add to ``table.md``): the table, or a note
    saying why the ablation could not be made (a long evaluation still gets its report)."""
    try:
        abl = n_ablation(records, specs, frames_by_method(specs))
    except AblationError as e:
        log.warning("%s", e)
        return None, f"The n ablation was not made: {e}\n"
    return abl, abl.markdown() if abl else ""
