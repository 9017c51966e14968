"""RAFT optical flow (torchvision), optional: weights come from a LOCAL file only.

torch and torchvision are imported when a :class:`RAFTFlow` is built, never at module import,
so the core stays importable on a companion computer without them. Nothing is downloaded:
pass ``weights_path`` to a ``state_dict`` saved from ``torchvision.models.optical_flow``
(``raft_small`` or ``raft_large``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.flow.base import FLOW_ESTIMATORS
from i2s_flight.flow.checks import check_image_pair
from i2s_flight.types import FlowField

RAFT_VARIANTS = ("small", "large")


def _import_torchvision_raft() -> tuple[Any, Any]:
    """(torch, torchvision.models.optical_flow) or an ImportError that says what to do."""
    try:
        import torch
        from torchvision.models import optical_flow
    except Exception as exc:  # torchvision may fail with RuntimeError beside a mismatched torch
        raise ImportError(
            "the 'raft' flow backend needs torch and a matching torchvision "
            "(pip install 'i2s-flight[raft]'); importing them failed: "
            f"{type(exc).__name__}: {exc}. Use flow 'dis' instead."
        ) from exc
    return torch, optical_flow


class RAFTFlow:
    """RAFT (Teed & Deng 2020) from ``a`` to ``b`` in pixels; images are padded to a multiple of 8."""

    def __init__(
        self,
        weights_path: str | Path,
        variant: str = "small",
        num_flow_updates: int = 12,
        device: str = "cpu",
    ) -> None:
        if variant not in RAFT_VARIANTS:
            raise ValueError(f"RAFTFlow.variant: expected one of {RAFT_VARIANTS}, got {variant!r}")
        if num_flow_updates < 1:
            raise ValueError(f"RAFTFlow.num_flow_updates: expected >= 1, got {num_flow_updates}")
        path = Path(weights_path)
        if not path.is_file():
            raise FileNotFoundError(
                f"RAFTFlow.weights_path: no file at {str(path)!r} (weights are loaded from a local "
                "file only, never downloaded)"
            )
        torch, optical_flow = _import_torchvision_raft()
        self._torch = torch
        build = optical_flow.raft_small if variant == "small" else optical_flow.raft_large
        model = build(weights=None, progress=False)
        state = torch.load(str(path), map_location=device, weights_only=True)
        model.load_state_dict(state)
        self._model = model.to(device).eval()
        self._device = device
        self.num_flow_updates = num_flow_updates
        self.name = f"raft-{variant}"

    def _to_tensor(self, rgb: np.ndarray, pad_hw: tuple[int, int]) -> Any:
        torch = self._torch
        t = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float()
        t = t / 127.5 - 1.0  # torchvision's Raft transforms: [0, 1] then normalise (0.5, 0.5)
        t = torch.nn.functional.pad(t[None], (0, pad_hw[1], 0, pad_hw[0]), mode="replicate")
        return t.to(self._device)

    def __call__(self, a_rgb: np.ndarray, b_rgb: np.ndarray) -> FlowField:
        a, b = check_image_pair(a_rgb, b_rgb, min_side=16)
        h, w = a.shape[:2]
        pad = ((-h) % 8, (-w) % 8)
        with self._torch.inference_mode():
            flows = self._model(
                self._to_tensor(a, pad),
                self._to_tensor(b, pad),
                num_flow_updates=self.num_flow_updates,
            )
        uv = flows[-1][0, :, :h, :w].permute(1, 2, 0).cpu().numpy().astype(np.float32)
        return FlowField(uv_px=uv, method=self.name)


FLOW_ESTIMATORS.register("raft")(RAFTFlow)
