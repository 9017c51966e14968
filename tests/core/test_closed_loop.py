"""Closed loop on the kinematic camera in the SITL door world (PyBullet renderer).

- The model: rendered DIS flow between two known poses agrees with ``L v`` (true depth).
- RTVS (defaults: flow-depth proxy, no privileged depth) servos from 20 random start offsets
  to a goal view 2 m in front of the door until PE < 650 (the authors' PyBullet stop), as a
  free camera (6 DoF: up to 0.5 m and 15 deg about any axis) and as a level multirotor solving
  in its 4 DoF (body translation up to 0.5 m and yaw up to 15 deg); 128x128 images.
- ``-m slow``: the same figures for RTVS, IBVS, LM, photometric VS and Cam-Axis (printed;
  asserted for RTVS only). ``benchmarks/closed_loop.py`` prints the same table.

Run with ``-s`` to see the summaries.
"""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from i2s_flight.flow import make_flow
from i2s_flight.servo.dof import DofSpec
from i2s_flight.servo.interaction import interaction_matrix, make_grid
from sitl.kinematic_sim import (
    CONTROLLER_NAMES,
    PE_THRESHOLD,
    DoorScene,
    TrialSpec,
    door_scene,
    random_offset,
    run_trials,
    se3_exp,
    summarise,
)

pytest.importorskip("pybullet")

SIZE = 128  # 64 px also converges, 18-20/20 over controller seeds, 128 px 19-20/20
SPEC6 = TrialSpec(dof="camera6", max_trans_m=0.5, max_rot_deg=15.0)
SPEC4 = TrialSpec(dof="multirotor4", max_trans_m=0.5, max_rot_deg=15.0)
RTVS_MIN_CONVERGED = 18


@pytest.fixture(scope="module")
def scene() -> Iterator[DoorScene]:
    sc = door_scene(seed=0, size=SIZE, standoff_m=2.0)
    yield sc
    sc.close()


def _textured_mask(
    rgb: np.ndarray, depth: np.ndarray, grid_u: np.ndarray, grid_v: np.ndarray
) -> np.ndarray:
    """Grid points with image gradient above the median and away from depth edges."""
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)
    grad = np.hypot(cv2.Sobel(g, cv2.CV_64F, 1, 0), cv2.Sobel(g, cv2.CV_64F, 0, 1))[grid_v, grid_u]
    d = depth.astype(np.float64)
    edge = np.hypot(cv2.Sobel(d, cv2.CV_64F, 1, 0), cv2.Sobel(d, cv2.CV_64F, 0, 1))[grid_v, grid_u]
    return (grad > np.median(grad)) & (edge < 0.5)


@pytest.mark.parametrize("kind", ["camera6", "multirotor4"])
def test_rendered_flow_agrees_with_the_interaction_model(scene: DoorScene, kind: str) -> None:
    """Two renders at known poses (small motion): DIS flow vs ``L J q`` with the true depth."""
    rng = np.random.default_rng(0)
    dis = make_flow("dis", preset="medium")
    K = scene.intrinsics
    dof = DofSpec.camera6() if kind == "camera6" else DofSpec.multirotor4(scene.T_body_cam)
    grid = make_grid(K, 2)
    for _ in range(3):
        if kind == "camera6":
            q = np.r_[rng.normal(size=3) * 0.03, rng.normal(size=3) * np.radians(0.6)]
        else:
            q = np.r_[rng.normal(size=3) * 0.03, rng.normal() * np.radians(0.8)]
        xi = dof.camera_twist(q)  # camera twist held for unit time
        T1 = scene.T_world_goal @ random_offset(rng, 0.2, 3.0)
        T2 = T1 @ se3_exp(xi)
        a, depth = scene.render(T1)
        b, _ = scene.render(T2)
        measured = grid.sample(dis(a, b).uv_px).astype(np.float64)
        L = interaction_matrix(grid.x, grid.y, grid.sample(depth))
        predicted = (L @ xi).reshape(-1, 2) * np.array([K.fx, K.fy])
        ok = _textured_mask(a, depth, grid.u_px, grid.v_px)
        assert ok.sum() > 0.3 * grid.n
        corr = np.corrcoef(predicted[ok].ravel(), measured[ok].ravel())[0, 1]
        assert np.sqrt(np.mean(predicted[ok] ** 2)) > 0.5  # a motion worth measuring
        assert corr >= 0.9, f"{kind}: correlation {corr:.3f} between L v and the DIS flow"


def _check(scene: DoorScene, spec: TrialSpec, label: str) -> None:
    results, mode = run_trials(scene, "rtvs", spec)
    n_ok = sum(r.converged for r in results)
    size = scene.intrinsics.width
    print(
        f"\n{summarise(f'rtvs {spec.dof} ({mode})', results)}  [PE < {PE_THRESHOLD:g}, {label}, {size} px]"
    )
    assert mode == "native"
    assert n_ok >= RTVS_MIN_CONVERGED, [
        (k, round(r.pe_start), round(r.pe_min), r.steps)
        for k, r in enumerate(results)
        if not r.converged
    ]
    for r in results:
        if r.converged:
            assert r.pe_final < PE_THRESHOLD and r.trans_err_m < 0.2


def test_rtvs_converges_as_a_free_camera(scene: DoorScene) -> None:
    _check(scene, SPEC6, "6 DoF, up to 0.5 m / 15 deg")


def test_rtvs_converges_in_the_four_multirotor_dof(scene: DoorScene) -> None:
    _check(scene, SPEC4, "4 DoF, up to 0.5 m / 15 deg yaw")


@pytest.mark.slow
def test_closed_loop_table_all_controllers(scene: DoorScene) -> None:
    """The figure for every controller (printed; asserted for RTVS only)."""
    lines = []
    for spec in (SPEC6, SPEC4):
        for name in CONTROLLER_NAMES:
            kwargs: dict[str, object] = (
                {} if name in ("rtvs", "cam-axis") else {"max_speed_m_s": 0.5}
            )
            results, mode = run_trials(scene, name, spec, **kwargs)
            lines.append(summarise(f"{name} {spec.dof} ({mode})", results))
            assert len(results) == spec.n_episodes
            if name == "rtvs":
                assert sum(r.converged for r in results) >= RTVS_MIN_CONVERGED
    print("\n" + "\n".join(lines))
