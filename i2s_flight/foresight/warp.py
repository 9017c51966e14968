"""``warp``: the learned image editor that flies the door by default.

The subgoal is the current frame warped by the homography of the next camera motion and
the wall ahead (:mod:`~i2s_flight.foresight.warp_geometry`), the six numbers predicted
from the view and the prompt by a small network (:mod:`~i2s_flight.foresight.warp_model`)
trained on this CPU (``i2s-flight train-foresight --kind warp``). It reads nothing but
the camera image and its intrinsics: no pose, no simulator (``privileged = False``).

Each ``imagine()``, in the backend's worker thread (the event loop keeps flying):

1. the view resized to the model's input (64 px, area filter), the six numbers predicted;
2. when the predicted motion is below ``arrive_m`` (0.2 m; the editor's steps are 0.6 m
   and its translation error about 0.1 m) and ``arrive_deg`` (5 deg) the editor says
   "you are there": the subgoal is the view itself, so the next subgoal equals it within
   ``eps_p`` and Algorithm 1 ends in front of the door, as with the oracle's last view;
   so too, with ``arrive_wall_m``, when the predicted wall is that near (the expert paths
   end 1 m before the door; a servo that follows the editor's small late corrections
   otherwise creeps on into the frame);
3. else the full-resolution frame is warped with the frame's own intrinsics.

``model_dir``: a folder with ``config.json`` and ``model.safetensors``. A relative path
is looked up from the working directory, then from this source tree's root (where the
shipped ``models/`` folder lies), so ``model_dir: models/door_cross`` works from any
folder of a clone.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from i2s_flight.foresight.base import (
    ARRIVED,
    FORESIGHTS,
    ForesightError,
    Observation,
    Subgoal,
    check_subgoal,
)
from i2s_flight.foresight.warp_geometry import WarpParams, warp_view

SOURCE_ROOT = Path(__file__).resolve().parents[2]
MODEL_KIND = "i2s-warp"  # = warp_model.MODEL_KIND (that module imports torch)


def resolve_model_dir(model_dir: str | Path) -> Path:
    """``model_dir`` as given if it exists, else relative to the source tree's root."""
    p = Path(model_dir).expanduser()
    if p.is_dir() or p.is_absolute():
        return p
    alt = SOURCE_ROOT / p
    return alt if alt.is_dir() else p


@FORESIGHTS.register("warp")
class WarpForesight:
    """The warp editor from ``model_dir`` (module docstring)."""

    name = "warp"
    model_kind = MODEL_KIND
    train_kind = "warp"  # train-foresight --kind
    privileged = False

    def __init__(
        self,
        model_dir: str | Path,
        *,
        arrive_m: float = 0.2,
        arrive_deg: float = 5.0,
        arrive_wall_m: float | None = None,
        step_scale: float = 1.0,
        torch_threads: int | None = 1,
    ) -> None:
        config = self._open_model(model_dir)
        for name, v in (("arrive_m", arrive_m), ("arrive_deg", arrive_deg)):
            if not (math.isfinite(v) and v >= 0):
                raise ForesightError(f"warp: {name} must be >= 0, got {v!r}")
        if arrive_wall_m is not None and not (math.isfinite(arrive_wall_m) and arrive_wall_m > 0):
            raise ForesightError(f"warp: arrive_wall_m must be > 0 or null, got {arrive_wall_m!r}")
        self.arrive_wall_m = None if arrive_wall_m is None else float(arrive_wall_m)
        if not (math.isfinite(step_scale) and 0.0 < step_scale <= 1.0):
            raise ForesightError(f"warp: step_scale must be in (0, 1], got {step_scale!r}")
        self.step_scale = float(step_scale)
        self.arrive_m, self.arrive_rad = float(arrive_m), math.radians(arrive_deg)
        self._start_worker(config, torch_threads)

    def _open_model(self, model_dir: str | Path) -> dict[str, Any]:
        """The model folder's config (ForesightError saying what is wrong)."""
        self.model_dir = resolve_model_dir(model_dir)
        cfg_path = self.model_dir / "config.json"
        try:
            config: dict[str, Any] = json.loads(cfg_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ForesightError(
                f"{self.name}: {str(self.model_dir)!r} has no config.json (looked in the "
                f"working directory and under {SOURCE_ROOT}); train one with "
                f"`i2s-flight train-foresight --kind {self.train_kind}`"
            ) from None
        except (OSError, ValueError) as e:
            raise ForesightError(f"{self.name}: cannot read {cfg_path}: {e}") from None
        if config.get("kind") != self.model_kind:
            raise ForesightError(
                f"{self.name}: {cfg_path} is not a {self.name} model (kind "
                f"{config.get('kind')!r}, expected {self.model_kind!r})"
            )
        return config

    def _start_worker(self, config: dict[str, Any], torch_threads: int | None) -> None:
        self.prompts = tuple(config.get("prompts", ()))
        self.size = int(config["size"])
        self.torch_threads = torch_threads
        self._model: Any = None
        self._executor: ThreadPoolExecutor | None = ThreadPoolExecutor(
            1, thread_name_prefix=self.name
        )
        self.calls = 0

    def reset(self) -> None:
        """The editor keeps no episode state."""

    async def load(self) -> None:
        await self._run(self._ensure_loaded)

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        if prompt not in self.prompts:
            raise ForesightError(
                f"{self.name}: model {str(self.model_dir)!r} was trained for "
                f"{list(self.prompts)}, not {prompt!r}"
            )
        frame = observation.frame
        if frame.intrinsics is None:
            raise ForesightError(f"{self.name}: the frame has no intrinsics (needed to warp it)")
        t0 = time.perf_counter()
        rgb, info = await self._run(self._edit, observation, prompt)
        self.calls += 1
        info["latency_s"] = time.perf_counter() - t0
        info["model"] = str(self.model_dir)
        subgoal = Subgoal(rgb=rgb, stamp_s=frame.stamp_s, source=self.name, info=info)
        return check_subgoal(self.name, subgoal, observation)

    async def close(self) -> None:
        executor, self._executor = self._executor, None
        if executor is not None:
            await asyncio.to_thread(executor.shutdown, wait=True, cancel_futures=True)
        self._model = None

    # --------------------------------------------------------------- worker side

    async def _run(self, fn: Any, *args: Any) -> Any:
        if self._executor is None:
            raise ForesightError(f"{self.name}: backend for {str(self.model_dir)!r} is closed")
        return await asyncio.get_running_loop().run_in_executor(self._executor, fn, *args)

    def _ensure_loaded(self) -> Any:
        if self._model is None:
            import torch

            from i2s_flight.foresight.warp_model import load_warp_model

            if self.torch_threads is not None:
                torch.set_num_threads(self.torch_threads)
            try:
                self._model = load_warp_model(self.model_dir)
            except ValueError as e:
                raise ForesightError(f"{self.name}: {e}") from e
        return self._model

    def _predict(
        self, images: list[np.ndarray], prompt: str, pose: np.ndarray | None = None
    ) -> np.ndarray:
        """The model's numbers for the views (main first), each resized to its input, and
        (models that read it) the camera pose vector."""
        import torch

        model = self._ensure_loaded()
        small = [
            cv2.resize(im, (self.size, self.size), interpolation=cv2.INTER_AREA) for im in images
        ]
        x = torch.from_numpy(np.ascontiguousarray(np.concatenate(small, axis=2)))
        x = x.permute(2, 0, 1)[None].float() / 255.0
        p = None if pose is None else torch.from_numpy(np.asarray(pose, dtype=np.float32))[None]
        with torch.no_grad():
            y = model(x, torch.tensor([model.prompt_index(prompt)]), p)
        return np.asarray(model.denormalise(y)[0])

    def _edit(self, observation: Observation, prompt: str) -> tuple[np.ndarray, dict[str, Any]]:
        rgb, K = observation.frame.rgb, observation.frame.intrinsics.K
        params = WarpParams.from_array(self._predict([rgb], prompt))
        arrived = params.motion_m < self.arrive_m and abs(params.dyaw_rad) < self.arrive_rad
        if self.arrive_wall_m is not None and params.wall_distance_m <= self.arrive_wall_m:
            arrived = True  # the wall is as near as the expert's last view: in front of the door
        if arrived:
            out = np.array(rgb, copy=True)
        else:
            out = warp_view(rgb, params.scaled(self.step_scale), K)
        info = {
            ARRIVED: bool(arrived),
            "t_m": [round(float(v), 4) for v in params.t_m],
            "dyaw_deg": round(math.degrees(params.dyaw_rad), 2),
            "wall_heading_deg": round(math.degrees(params.wall_heading_rad), 2),
            "wall_distance_m": round(params.wall_distance_m, 3),
        }
        return out, info
