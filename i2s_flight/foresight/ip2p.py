"""``ip2p``: learned foresight, InstructPix2Pix (single- or multi-view) from a local folder.

The model folder is one written by :func:`i2s_flight.foresight.models.save_model`
(diffusers' ``save_pretrained`` plus ``i2s_model.json``). The manifest is checked when the
backend is built; the weights load on the first :meth:`IP2PForesight.imagine` (or an
explicit ``await load()``), in the backend's worker thread.

Each ``imagine()``:

1. checks the observation has as many auxiliary frames as the model has auxiliary views;
2. in the worker thread (the event loop keeps running; flying goes on): resizes the main
   and auxiliary views to the model's square image size, runs the pipeline (``steps``
   denoising steps, guidance s_I = ``image_guidance``, s_T = ``text_guidance``, a fresh
   generator seeded with ``seed``, so the same view gives the same subgoal), and resizes the
   subgoal back to the observation's size;
3. returns a :class:`Subgoal` with ``info = {steps, latency_s, model, ...}``.

A cancelled ``imagine()`` stops the worker at the next denoising step; the backend stays
usable. torch and diffusers are imported in the worker, on first use.
"""

from __future__ import annotations

import asyncio
import gc
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from i2s_flight.foresight.base import (
    FORESIGHTS,
    ForesightError,
    Observation,
    Subgoal,
    check_subgoal,
)
from i2s_flight.foresight.models import SCHEDULERS, ModelFolderError, ModelInfo, read_manifest


class _Interrupted(Exception):
    """Raised inside the denoising loop when the imagine() that asked for it was cancelled."""


def resize_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """An HxWx3 uint8 image at ``width`` x ``height`` (area when shrinking, bilinear when
    growing; unchanged when already that size). Training should resize the same way."""
    h, w = rgb.shape[:2]
    if (w, h) == (width, height):
        return rgb
    interp = cv2.INTER_AREA if width * height < w * h else cv2.INTER_LINEAR
    return cv2.resize(rgb, (width, height), interpolation=interp)


@FORESIGHTS.register("ip2p")
class IP2PForesight:
    """InstructPix2Pix foresight from ``model_dir``.

    ``steps``, ``image_guidance`` (s_I), ``text_guidance`` (s_T): paper defaults 100 / 1.5 /
    7.5. ``scheduler``: one of :data:`~i2s_flight.foresight.models.SCHEDULERS`, built from
    the saved scheduler's config. ``device`` / ``dtype``: ``"auto"`` is CUDA in float16
    when there is a GPU, else the CPU in float32. ``prompt_override``: use this prompt
    whatever the caller asks (an empty caller prompt falls back to the training prompt in
    the manifest). ``torch_threads``: if given, ``torch.set_num_threads`` at load (process
    wide). ``freeze_gc``: at load, ``gc.freeze()`` the objects the ML imports left (process
    wide), so that no full garbage collection stalls the event loop for tenths of a second.
    """

    name = "ip2p"
    privileged = False

    def __init__(
        self,
        model_dir: str | Path,
        steps: int = 100,
        image_guidance: float = 1.5,
        text_guidance: float = 7.5,
        scheduler: str = "euler_ancestral",
        seed: int = 0,
        device: str = "auto",
        dtype: Any = "auto",
        prompt_override: str | None = None,
        torch_threads: int | None = None,
        freeze_gc: bool = True,
    ) -> None:
        if not (isinstance(steps, int) and steps >= 1):
            raise ForesightError(f"ip2p: steps must be an int >= 1, got {steps!r}")
        for field_name, value in (
            ("image_guidance", image_guidance),
            ("text_guidance", text_guidance),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ForesightError(f"ip2p: {field_name} must be finite and >= 0, got {value!r}")
        if scheduler not in SCHEDULERS:
            raise ForesightError(
                f"ip2p: unknown scheduler {scheduler!r}; known: {', '.join(SCHEDULERS)}"
            )
        if torch_threads is not None and torch_threads < 1:
            raise ForesightError(f"ip2p: torch_threads must be >= 1, got {torch_threads}")
        self.model_dir = Path(model_dir)
        try:
            self.model_info: ModelInfo = read_manifest(self.model_dir)
        except ModelFolderError as e:
            raise ForesightError(f"ip2p: {e}") from e
        self.steps = steps
        self.image_guidance = float(image_guidance)
        self.text_guidance = float(text_guidance)
        self.scheduler = scheduler
        self.seed = int(seed)
        self.device = device
        self.dtype = dtype
        self.prompt_override = prompt_override
        self.torch_threads = torch_threads
        self.freeze_gc = freeze_gc
        self.calls = 0
        self._pipe: Any = None
        self._load_s: float | None = None
        self._executor: ThreadPoolExecutor | None = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="ip2p"
        )
        self._cancel: threading.Event | None = None

    @property
    def pipeline(self) -> Any:
        """The loaded pipeline (None until the first imagine() or load())."""
        return self._pipe

    # --------------------------------------------------------------- protocol

    def reset(self) -> None:
        self.calls = 0  # the model keeps no episode state

    async def load(self) -> None:
        """Load the weights now (in the worker thread) instead of on the first imagine()."""
        await self._run(self._ensure_loaded)

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        # 1. Views, prompt and this call's settings (read once: a service may change them).
        steps, seed = self.steps, int(self.seed)
        if not (isinstance(steps, int) and steps >= 1):
            raise ForesightError(f"ip2p: steps must be an int >= 1, got {steps!r}")
        n_aux = self.model_info.n_aux_views
        if len(observation.aux_frames) != n_aux:
            raise ForesightError(
                f"ip2p: model {str(self.model_dir)!r} takes {n_aux} auxiliary view(s), the "
                f"observation has {len(observation.aux_frames)} aux frame(s)"
            )
        used_prompt = self.prompt_override if self.prompt_override is not None else prompt
        if not used_prompt:
            used_prompt = self.model_info.prompt
        main = observation.rgb.copy()  # the worker reads them while the caller goes on
        aux = [f.rgb.copy() for f in observation.aux_frames]
        # 2. Generation in the worker thread; cancelling stops it at the next step.
        cancel = threading.Event()
        self._cancel = cancel
        t0 = time.perf_counter()
        try:
            rgb = await self._run(self._generate, main, aux, used_prompt, steps, seed, cancel)
        except asyncio.CancelledError:
            cancel.set()
            raise
        except _Interrupted:
            raise ForesightError(
                f"ip2p: backend for {str(self.model_dir)!r} was closed while imagining"
            ) from None
        latency_s = time.perf_counter() - t0
        # 3. The subgoal, the observation's size.
        self.calls += 1
        info: dict[str, Any] = {
            "steps": steps,
            "latency_s": latency_s,
            "model": str(self.model_dir),
            "config": self.model_info.config,
            "n_aux_views": n_aux,
            "image_size": self.model_info.image_size,
            "scheduler": self.scheduler,
            "seed": seed,
            "image_guidance": self.image_guidance,
            "text_guidance": self.text_guidance,
            "prompt": used_prompt,
            "call": self.calls,
        }
        if self._load_s is not None and self.calls == 1:
            info["load_s"] = self._load_s
        subgoal = Subgoal(rgb=rgb, stamp_s=observation.frame.stamp_s, source=self.name, info=info)
        return check_subgoal(self.name, subgoal, observation)

    async def close(self) -> None:
        """Stop any generation at its next step, wait for the worker, drop the model."""
        if self._cancel is not None:
            self._cancel.set()
        executor, self._executor = self._executor, None
        if executor is not None:
            await asyncio.to_thread(executor.shutdown, wait=True, cancel_futures=True)
        self._pipe = None

    # --------------------------------------------------------------- worker side

    async def _run(self, fn: Any, *args: Any) -> Any:
        if self._executor is None:
            raise ForesightError(f"ip2p: backend for {str(self.model_dir)!r} is closed")
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, fn, *args)

    def _ensure_loaded(self) -> Any:
        if self._pipe is not None:
            return self._pipe
        t0 = time.perf_counter()
        import torch

        from i2s_flight.foresight.models import load_model, make_scheduler

        if self.freeze_gc:
            # torch + diffusers + transformers leave ~400 k objects; a full collection walks
            # them all with the GIL held (0.3-0.7 s measured here), stalling the event loop
            # whoever triggers it. Frozen objects are skipped by every later collection.
            gc.freeze()
        if self.torch_threads is not None:
            torch.set_num_threads(self.torch_threads)
        try:
            pipe = load_model(self.model_dir, device=self.device, dtype=self.dtype)
        except ModelFolderError as e:
            raise ForesightError(f"ip2p: {e}") from e
        pipe.scheduler = make_scheduler(self.scheduler, pipe.scheduler.config)
        self._load_s = time.perf_counter() - t0
        self._pipe = pipe
        return pipe

    def _generate(
        self,
        main: np.ndarray,
        aux: list[np.ndarray],
        prompt: str,
        steps: int,
        seed: int,
        cancel: threading.Event,
    ) -> np.ndarray:
        if cancel.is_set():
            raise _Interrupted
        pipe = self._ensure_loaded()
        import torch

        size = self.model_info.image_size

        def to_input(rgb: np.ndarray) -> np.ndarray:
            return resize_rgb(rgb, size, size).astype(np.float32) / 255.0

        def stop_if_cancelled(
            _pipe: Any, _i: int, _t: Any, tensors: dict[str, Any]
        ) -> dict[str, Any]:
            if cancel.is_set():
                raise _Interrupted
            return tensors

        generator = torch.Generator(device=pipe.device).manual_seed(seed)
        try:
            out = pipe(
                prompt,
                image=to_input(main),
                aux_images=[to_input(a) for a in aux],
                num_inference_steps=steps,
                guidance_scale=self.text_guidance,
                image_guidance_scale=self.image_guidance,
                generator=generator,
                output_type="np",
                callback_on_step_end=stop_if_cancelled,
            )
        except _Interrupted:
            raise
        except Exception as e:
            raise ForesightError(
                f"ip2p: generation with {str(self.model_dir)!r} failed: {type(e).__name__}: {e}"
            ) from e
        img = np.asarray(out.images[0], dtype=np.float32)
        rgb = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        h, w = main.shape[:2]
        return np.ascontiguousarray(resize_rgb(rgb, w, h))
