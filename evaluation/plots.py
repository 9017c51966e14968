"""The paper's figures from episode records (matplotlib, Agg; the ``plots`` extra)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from evaluation.episodes import EpisodeRecord

if TYPE_CHECKING:
    from evaluation.reach_report import ReachRow
    from evaluation.report import MethodRow


def plot_results(
    folder: Path,
    rows: Sequence[MethodRow],
    records: Sequence[EpisodeRecord],
    specs: dict[str, str],
    scene_seed: int,
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []

    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = [r.spec for r in rows]
    rates = [r.rate for r in rows]
    # max(0, .): at 0/n and n/n the Wilson bound meets the rate up to rounding
    err = [
        [max(0.0, r.rate - r.ci_low) for r in rows],
        [max(0.0, r.ci_high - r.rate) for r in rows],
    ]
    ax.bar(names, rates, yerr=err, capsize=4, color="#4c72b0")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95% CI)")
    ax.set_title("door crossing: success by method")
    ax.tick_params(axis="x", labelrotation=20)
    fig.tight_layout()
    written.append(folder / "success_by_method.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    scene = {r.method: r for r in records if r.seed == scene_seed}
    panels = (
        ("pe_per_step", "photometric error", lambda r: r.pe_per_step),
        ("speed_per_step", "translational speed (m/s)", lambda r: r.speed_m_s),
        ("rot_speed_per_step", "rotational speed (rad/s)", lambda r: r.rot_speed_rad_s),
    )
    for name, ylabel, series in panels:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for key, spec in specs.items():
            rec = scene.get(key)
            if rec is not None and series(rec):
                ax.plot(series(rec), label=f"{spec} ({rec.outcome})", linewidth=1)
        ax.set_xlabel("control step")
        ax.set_ylabel(ylabel)
        ax.set_title(f"scene {scene_seed}")
        if ax.get_legend_handles_labels()[0]:  # no servo steps at all: an empty panel
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no servo steps", ha="center", va="center", transform=ax.transAxes)
        fig.tight_layout()
        written.append(folder / f"{name}_seed{scene_seed}.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return written


def plot_reach_success(
    folder: Path, rows: Sequence[ReachRow], specs: dict[str, str], tasks: Sequence[str]
) -> Path:
    """Grouped bars: success rate (95% Wilson interval) per task, one bar per method,
    and the methods' overall rates as the last group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from evaluation.reach_report import ALL_TASKS

    folder.mkdir(parents=True, exist_ok=True)
    groups = [*tasks, ALL_TASKS]
    x = np.arange(len(groups))
    width = 0.8 / max(1, len(specs))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(groups)), 3.8))
    for i, (key, spec) in enumerate(specs.items()):
        by_task = {r.task: r for r in rows if r.method == key}
        found = [by_task.get(g) for g in groups]
        rates = [r.rate if r else 0.0 for r in found]
        err = [
            [max(0.0, r.rate - r.ci_low) if r else 0.0 for r in found],
            [max(0.0, r.ci_high - r.rate) if r else 0.0 for r in found],
        ]
        ax.bar(x + (i - (len(specs) - 1) / 2) * width, rates, width, yerr=err, capsize=3,
               label=spec)  # fmt: skip
    ax.set_xticks(x, groups)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95% CI)")
    ax.set_title("reach: success by task and method")
    ax.legend(fontsize=7)
    ax.tick_params(axis="x", labelrotation=15)
    fig.tight_layout()
    path = folder / "success_by_task.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
