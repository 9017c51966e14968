"""Plots of a run folder's flight log (``<run>/plots/*.png``), written after a flight.

Needs matplotlib (the ``plots`` extra); the flight log itself (:mod:`.flightlog`) does not.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from i2s_flight.app.flightlog import read_log
from i2s_flight.app.run_folder import RunFolder


def _as_float(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def _diagnostics_figure(
    figure: Any, steps: list[int], info: list[dict[str, Any]], changes: list[int]
) -> Any:
    """The controller's own per-step figures (``servo`` records' ``info``): how much of the
    target flow its model explains (its chosen action's loss and the best possible, 1 = not
    moving), the target flow's size, the depth it assumed and its horizon."""
    fig = figure(figsize=(7, 7))
    panels = [
        (("loss_best", "loss_lsq"), "loss (1 = not moving)"),
        (("flow_goal_rms_px",), "target flow rms (px)"),
        (("depth_median",), "depth median (m)"),
        (("horizon", "horizon_effective"), "horizon (steps)"),
    ]
    for k, (keys, label) in enumerate(panels, start=1):
        ax = fig.add_subplot(len(panels), 1, k)
        for key in keys:
            ys = [_as_float(i.get(key)) for i in info]
            if any(math.isfinite(y) for y in ys):
                ax.plot(steps, ys, lw=1.0, label=key)
        for s in changes:
            ax.axvline(s, color="0.6", ls="--", lw=0.8)
        ax.set_ylabel(label, fontsize=8)
        ax.legend(loc="upper right", fontsize=7)
        ax.grid(True, alpha=0.3)
    fig.axes[-1].set_xlabel("servo step")
    return fig


def _setpoint_axes(setpoints: list[dict[str, Any]]) -> tuple[list[str], list[Any]]:
    """The axes a run's setpoints have: a drone's body velocity and yaw rate, or an arm's
    camera twist (``v_cam_m_s``, ``w_cam_rad_s``), with a getter per axis."""

    def getter(key: str, k: int) -> Any:
        def get(cmd: Any) -> float:
            if not isinstance(cmd, dict):
                return math.nan
            v = cmd.get(key)
            if key == "yaw_rate_rad_s":
                return _as_float(v)
            return _as_float(v[k]) if isinstance(v, list | tuple) and len(v) > k else math.nan

        return get

    sent = [r["sent"] for r in setpoints if isinstance(r.get("sent"), dict)]
    if sent and "v_cam_m_s" in sent[0]:  # the arm: a camera twist
        names = ["x", "y", "z"]
        labels = [f"v_cam {n} (m/s)" for n in names] + [f"w_cam {n} (rad/s)" for n in names]
        comps = [getter("v_cam_m_s", k) for k in range(3)] + [
            getter("w_cam_rad_s", k) for k in range(3)
        ]
        return labels, comps
    labels = ["forward (m/s)", "right (m/s)", "down (m/s)", "yaw rate (rad/s)"]
    comps = [getter("v_level_frd_m_s", k) for k in range(3)] + [getter("yaw_rate_rad_s", 0)]
    return labels, comps


def plot_run(folder: str | Path | RunFolder) -> list[Path]:
    """PNG plots of a run into ``<run>/plots/``; returns the files written.

    - ``photometric_error.png``: photometric error per servo step (log scale), subgoal
      changes and eps_phi marked (the paper's Fig. 3a), and the error as seen before the
      tilt was taken out;
    - ``servo_diagnostics.png``: the controller's per-step figures (its loss against the
      best possible, the target flow, its depth and horizon), when it logged them;
    - ``velocity.png``: translational and rotational speed per servo step (Fig. 3c, 3d);
    - ``setpoints.png``: sent (and requested) body velocity and yaw rate over time (an
      arm's run: its camera twist), with the governor's clips marked.

    Needs matplotlib (the ``plots`` extra); uses the Agg canvas, never a window.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("plot_run needs matplotlib: pip install 'i2s-flight[plots]'") from e

    run = folder if isinstance(folder, RunFolder) else RunFolder.existing(folder)
    records = read_log(run.log_path)
    out_dir = run.path / "plots"
    out_dir.mkdir(exist_ok=True)
    written: list[Path] = []

    def save(fig: Figure, name: str) -> None:
        FigureCanvasAgg(fig)
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=100)
        written.append(path)

    servo = [r for r in records if r.get("kind") == "servo"]
    if servo:
        steps = [int(r.get("step", i)) for i, r in enumerate(servo)]
        pe = [_as_float(r.get("photometric_error")) for r in servo]
        subgoals = [r.get("subgoal", 0) for r in servo]
        changes = [steps[i] for i in range(1, len(servo)) if subgoals[i] != subgoals[i - 1]]

        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot()
        info = [r.get("info") or {} for r in servo]
        raw = [_as_float(i.get("pe_raw")) for i in info]
        if any(math.isfinite(v) for v in raw) and raw != pe:
            ax.plot(steps, raw, lw=0.8, color="0.7", label="as seen (with the tilt)")
        ax.plot(steps, pe, lw=1.2, label="photometric error")
        eps = sorted(
            {float(r["eps_phi"]) for r in records if r.get("kind") == "subgoal" and "eps_phi" in r}
        )
        for eps_v in eps:
            ax.axhline(eps_v, color="tab:red", ls=":", lw=1.0, label=f"eps_phi {eps_v:g}")
        if any(v > 0 for v in pe if math.isfinite(v)):
            ax.set_yscale("log")
        for s in changes:
            ax.axvline(s, color="0.6", ls="--", lw=0.8)
        ax.legend(loc="upper right", fontsize=8)
        ax.set_xlabel("servo step")
        ax.set_ylabel("photometric error")
        ax.set_title(f"{run.name}: photometric error ({len(set(subgoals))} subgoals)")
        ax.grid(True, alpha=0.3)
        save(fig, "photometric_error.png")
        if any(info):
            save(_diagnostics_figure(Figure, steps, info, changes), "servo_diagnostics.png")

        fig = Figure(figsize=(7, 5))
        ax_v, ax_w = fig.subplots(2, 1, sharex=True)
        ax_v.plot(steps, [_as_float(r.get("speed_m_s")) for r in servo], lw=1.2)
        ax_v.set_ylabel("|v| (m/s)")
        ax_v.set_title(f"{run.name}: translational and rotational speed")
        ax_w.plot(steps, [_as_float(r.get("rot_speed_rad_s")) for r in servo], lw=1.2, c="C1")
        ax_w.set_ylabel("|w| (rad/s)")
        ax_w.set_xlabel("servo step")
        for ax in (ax_v, ax_w):
            for s in changes:
                ax.axvline(s, color="0.6", ls="--", lw=0.8)
            ax.grid(True, alpha=0.3)
        save(fig, "velocity.png")

    setpoints = [r for r in records if r.get("kind") == "setpoint"]
    if setpoints:
        t = [_as_float(r.get("t_s")) for r in setpoints]
        labels, comps = _setpoint_axes(setpoints)
        fig = Figure(figsize=(8, 1.5 * len(labels) + 0.5))
        axes = fig.subplots(len(labels), 1, sharex=True)
        for ax, label, comp in zip(axes, labels, comps, strict=True):
            req = [comp(r.get("requested")) for r in setpoints]
            sent = [comp(r.get("sent")) for r in setpoints]
            ax.plot(t, req, ls="--", lw=0.8, c="0.5", label="requested")
            ax.plot(t, sent, lw=1.2, c="C0", label="sent")
            clipped = [i for i, r in enumerate(setpoints) if r.get("clipped")]
            if clipped:
                ax.plot([t[i] for i in clipped], [sent[i] for i in clipped], "x", c="C3", ms=3)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=7)
        axes[0].set_title(f"{run.name}: setpoints (x: clipped by the governor)")
        axes[-1].set_xlabel("t (s)")
        save(fig, "setpoints.png")
    return written
