"""The paper's figures from episode records (matplotlib, Agg; the ``plots`` extra)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from evaluation.episodes import EpisodeRecord

if TYPE_CHECKING:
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
        ax.legend(fontsize=7)
        fig.tight_layout()
        written.append(folder / f"{name}_seed{scene_seed}.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return written
