"""``reach_warp``: the learned image editor of the reach missions (the arm's wrist camera).

The door's warp editor (:mod:`~i2s_flight.foresight.warp`) for six degrees of freedom:
the same small network (:mod:`~i2s_flight.foresight.warp_model`, kind
``i2s-reach-warp``) reads the wrist view and, multi-view, the overhead camera's view
beside it, plus the prompt, and predicts where the pre-grasp camera is (seven numbers of
:mod:`~i2s_flight.foresight.reach_geometry`); the subgoal is the wrist frame warped to a
step of at most ``step_m`` and ``step_rad`` along the straight way there. It reads the
images and their intrinsics only: no pose, no depth, no simulator (``privileged =
False``); trained with ``i2s-flight train-foresight --kind reach-warp``.

Each ``imagine()``, in the backend's worker thread:

1. the views resized to the model's input (area filter), the seven numbers predicted;
2. when the predicted pre-grasp pose is within ``arrive_m`` and ``arrive_deg`` the
   editor says "you are there": the subgoal is the view itself, so the next subgoal
   equals it within ``eps_p`` and Algorithm 1 ends (as with the oracle's last view);
3. else the full-resolution wrist frame is warped with the frame's own intrinsics.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.foresight.base import ARRIVED, FORESIGHTS, ForesightError, Observation
from i2s_flight.foresight.reach_geometry import ReachParams, pose_vector, warp_view
from i2s_flight.foresight.warp import WarpForesight

MODEL_KIND = "i2s-reach-warp"  # = warp_model.REACH_MODEL_KIND (that module imports torch)


@FORESIGHTS.register("reach_warp")
class ReachWarpForesight(WarpForesight):
    """The arm's warp editor from ``model_dir`` (module docstring)."""

    name = "reach_warp"
    model_kind = MODEL_KIND
    train_kind = "reach-warp"

    def __init__(  # the door's options do not apply: its own
        self,
        model_dir: str | Path,
        *,
        step_m: float = 0.1,
        step_rad: float = 0.2,
        arrive_m: float = 0.01,
        arrive_deg: float = 1.5,
        torch_threads: int | None = 1,
    ) -> None:
        config = self._open_model(model_dir)
        for name, v in (("step_m", step_m), ("step_rad", step_rad)):
            if not (math.isfinite(v) and v > 0):
                raise ForesightError(f"reach_warp: {name} must be > 0, got {v!r}")
        for name, v in (("arrive_m", arrive_m), ("arrive_deg", arrive_deg)):
            if not (math.isfinite(v) and v >= 0):
                raise ForesightError(f"reach_warp: {name} must be >= 0, got {v!r}")
        self.step_m, self.step_rad = float(step_m), float(step_rad)
        self.arrive_m, self.arrive_rad = float(arrive_m), math.radians(arrive_deg)
        self.views = int(config.get("views", 1))
        self.pose_inputs = int(config.get("pose_inputs", 0))
        self._start_worker(config, torch_threads)

    def _edit(self, observation: Observation, prompt: str) -> tuple[np.ndarray, dict[str, Any]]:
        frame = observation.frame
        images = [frame.rgb]
        if self.views > 1:
            aux = observation.aux_frames
            if len(aux) < self.views - 1:
                raise ForesightError(
                    f"reach_warp: model {str(self.model_dir)!r} is multi-view ({self.views} "
                    f"views) but the observation has {len(aux)} auxiliary frame(s); set "
                    "camera.overhead: true in the mission"
                )
            images += [f.rgb for f in aux[: self.views - 1]]
        pose = None
        if self.pose_inputs:
            if observation.camera_pose is None:
                raise ForesightError(
                    f"reach_warp: model {str(self.model_dir)!r} reads the arm's wrist-camera "
                    "pose (its kinematics) and the observation has none"
                )
            pose = pose_vector(observation.camera_pose)[0]
        params = ReachParams.from_array(self._predict(images, prompt, pose))
        arrived = params.distance_m < self.arrive_m and params.angle_rad < self.arrive_rad
        fraction = params.step_fraction(self.step_m, self.step_rad)
        if arrived:
            out = np.array(frame.rgb, copy=True)
        else:
            out = warp_view(frame.rgb, params, fraction, frame.intrinsics.K)
        info = {
            ARRIVED: bool(arrived),
            "t_m": [round(float(v), 4) for v in params.t_m],
            "angle_deg": round(math.degrees(params.angle_rad), 2),
            "standoff_m": round(params.standoff_m, 3),
            "fraction": round(fraction, 3),
        }
        return out, info
