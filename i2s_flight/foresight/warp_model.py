"""The ``warp`` editor's network: the current view and the prompt in, six numbers out.

A small convolutional network (four stride-2 stages at 64 px with two coordinate
channels, so it knows where in the image the door frame is), a learned vector per known
prompt that modulates its head (FiLM), and the six numbers of
:mod:`~i2s_flight.foresight.warp_geometry` out, standardised by the training set's mean
and spread (kept in the config, so the raw output means the same in every model).

A model folder holds ``config.json`` (architecture, prompts, input size, target
statistics, how it was trained) and ``model.safetensors``. Nothing is downloaded:
:func:`load_warp_model` reads a local folder; tests build tiny ones from a config.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from i2s_flight.foresight.warp_geometry import PARAM_NAMES

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
MODEL_KIND = "i2s-warp"
#: The arm's editor (:mod:`~i2s_flight.foresight.reach_warp`): the same network with the
#: seven numbers of :mod:`~i2s_flight.foresight.reach_geometry` out and, multi-view, the
#: overhead view's channels beside the wrist view's.
REACH_MODEL_KIND = "i2s-reach-warp"
KINDS = (MODEL_KIND, REACH_MODEL_KIND)


@dataclass
class WarpNetConfig:
    size: int = 64
    channels: tuple[int, ...] = (16, 32, 64, 128)
    hidden: int = 256
    prompts: tuple[str, ...] = ("cross the door",)
    target_mean: tuple[float, ...] = (0.0,) * 6
    target_std: tuple[float, ...] = (1.0,) * 6
    spacing_m: float = 0.6  # the step its targets were made with (documentation)
    trained: dict[str, Any] = field(default_factory=dict)
    kind: str = MODEL_KIND
    params: tuple[str, ...] = PARAM_NAMES  # the output numbers, in order
    views: int = 1  # RGB images stacked along the channels (main view first)
    # Numbers of the robot's own camera pose (the arm's kinematics: R_base_cam row-major
    # and p_base_cam_m, 12) added to the image features; 0: images only.
    pose_inputs: int = 0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> WarpNetConfig:
        if d.get("kind") not in KINDS:
            raise ValueError(
                f"not a warp model config (kind {d.get('kind')!r}, expected one of {list(KINDS)})"
            )
        fields = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        for k in ("channels", "prompts", "target_mean", "target_std", "params"):
            if k in fields:
                fields[k] = tuple(fields[k])
        return cls(**fields)


def _block(c_in: int, c_out: int, second: bool) -> nn.Sequential:
    """A stride-2 stage; all but the first (full-resolution, the costly one on a CPU)
    add a second 3x3 convolution."""
    layers: list[nn.Module] = [
        nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.SiLU(),
    ]
    if second:
        layers += [
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.SiLU(),
        ]
    return nn.Sequential(*layers)


class WarpNet(nn.Module):
    def __init__(self, config: WarpNetConfig) -> None:
        super().__init__()
        self.config = config
        chans = [3 * config.views + 2, *config.channels]  # RGB per view + x, y coordinates
        self.stages = nn.Sequential(
            *[_block(a, b, i > 0) for i, (a, b) in enumerate(zip(chans, chans[1:], strict=False))]
        )
        side = config.size // 2 ** len(config.channels)
        self.flat = config.channels[-1] * side * side
        self.fc = nn.Linear(self.flat, config.hidden)
        self.pose = nn.Linear(config.pose_inputs, config.hidden) if config.pose_inputs else None
        self.prompt = nn.Embedding(len(config.prompts), 2 * config.hidden)
        nn.init.zeros_(self.prompt.weight)
        self.head = nn.Sequential(
            nn.SiLU(),
            nn.Linear(config.hidden, config.hidden),
            nn.SiLU(),
            nn.Linear(config.hidden, len(config.params)),
        )
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, config.size), torch.linspace(-1, 1, config.size), indexing="ij"
        )
        self.register_buffer("coords", torch.stack([xs, ys])[None], persistent=False)

    def forward(
        self, rgb: torch.Tensor, prompt_index: torch.Tensor, pose: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``rgb``: N x 3V x S x S in [0, 1]; ``pose``: N x pose_inputs (models that take
        it); returns N x P standardised numbers."""
        coords: torch.Tensor = self.coords  # type: ignore[assignment]
        x = torch.cat([rgb * 2.0 - 1.0, coords.expand(rgb.shape[0], -1, -1, -1)], dim=1)
        h = self.fc(self.stages(x).flatten(1))
        if self.pose is not None:
            if pose is None:
                raise ValueError("this model reads the camera pose too; none was given")
            h = h + self.pose(pose)
        scale, shift = self.prompt(prompt_index).chunk(2, dim=1)
        return self.head(h * (1.0 + scale) + shift)

    def prompt_index(self, prompt: str) -> int:
        try:
            return self.config.prompts.index(prompt)
        except ValueError:
            raise KeyError(
                f"warp model: prompt {prompt!r} was not trained; it knows {list(self.config.prompts)}"
            ) from None

    def denormalise(self, y: torch.Tensor) -> np.ndarray:
        mean = np.asarray(self.config.target_mean, dtype=np.float64)
        std = np.asarray(self.config.target_std, dtype=np.float64)
        return y.detach().double().cpu().numpy() * std + mean


def save_warp_model(model: WarpNet, folder: Path) -> Path:
    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    tmp = folder / (WEIGHTS_FILE + ".tmp")
    save_file(state, str(tmp))
    tmp.replace(folder / WEIGHTS_FILE)
    (folder / CONFIG_FILE).write_text(json.dumps(model.config.to_json(), indent=1) + "\n")
    return folder


def load_warp_model(folder: str | Path) -> WarpNet:
    """The model in a local folder; ValueError naming what is missing or wrong."""
    from safetensors.torch import load_file

    folder = Path(folder)
    cfg_path, weights = folder / CONFIG_FILE, folder / WEIGHTS_FILE
    for p in (cfg_path, weights):
        if not p.is_file():
            raise ValueError(
                f"warp model {str(folder)!r}: no {p.name} (train one with `i2s-flight train-foresight --kind warp`)"
            )
    config = WarpNetConfig.from_json(json.loads(cfg_path.read_text()))
    model = WarpNet(config)
    model.load_state_dict(load_file(str(weights)))
    model.eval()
    return model
