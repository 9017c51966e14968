"""Pose-Diffusion, the paper's action baseline: a simplified Diffusion Policy that predicts
the camera's next motion straight from its current image (no subgoal image, no servoing).

1. **Actions.** From the expert camera poses of a demonstration (``T_ned_cam`` per frame),
   the action of frame ``k`` is the motion to frame ``k + 1`` in camera ``k``'s own frame
   (OpenCV optical axes: x right, y down, z forward): translation (m) and rotation vector
   (rad), :mod:`i2s_flight.policy.actions`. ``camera6`` keeps all six; ``camera4`` the four a
   multirotor flies (x, y, z and the rotation about the camera's y axis, its yaw when the
   camera is level). The last frame's action is zero: "arrived". With ``horizon`` H > 1
   the policy predicts the next H steps (each in its own start frame), zeros past the end.
2. **Model.** A small CNN encodes the image into a feature vector; an MLP denoiser, FiLM-
   conditioned on that feature and the diffusion timestep, predicts the noise added to the
   (normalised) action vector. diffusers' ``DDPMScheduler`` adds the noise in training;
   ``DDIMScheduler`` (eta = 0) samples in ``steps`` steps from the same schedule.
3. **Folder.** ``config.json`` (the :class:`PolicyConfig`, its action normalisation and
   what trained it) and ``model.safetensors``; :meth:`PoseDiffusionPolicy.load` names the
   file that is missing or wrong.

The skill that flies it is ``mission_skills/pose_diffusion.py``; training is :mod:`.train`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from safetensors.torch import load_file, save_file
from torch import nn

from i2s_flight.policy.actions import action_indices

POLICY_FORMAT = "i2s-pose-diffusion"
POLICY_FORMAT_VERSION = 1
CONFIG_JSON = "config.json"
WEIGHTS = "model.safetensors"

_EPS_RANGE = 1e-3  # half-range floor of the normalisation (a dimension that never moves)


class PolicyFolderError(ValueError):
    """A model folder that is missing or malformed; the message names the file."""


# ---------------------------------------------------------------------------- config


@dataclass(frozen=True)
class PolicyConfig:
    """The architecture, the action space and the action normalisation (per entry of the
    flattened ``horizon x D`` action: ``action_low`` / ``action_high``, from the data)."""

    image_size: int = 64
    action_space: str = "camera4"
    horizon: int = 1
    channels: tuple[int, ...] = (16, 32, 64, 128)
    feature_dim: int = 256
    hidden_dim: int = 256
    blocks: int = 3
    train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    action_low: tuple[float, ...] = ()
    action_high: tuple[float, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        n = self.flat_dim  # checks action_space
        low = tuple(float(x) for x in self.action_low) or (-1.0,) * n
        high = tuple(float(x) for x in self.action_high) or (1.0,) * n
        object.__setattr__(self, "action_low", low)
        object.__setattr__(self, "action_high", high)
        checks = [
            ("image_size", 16 <= self.image_size <= 512, "16..512 px"),
            ("horizon", 1 <= self.horizon <= 16, "1..16"),
            ("channels", bool(self.channels) and min(self.channels) >= 1, "positive widths"),
            ("feature_dim", self.feature_dim >= 1, ">= 1"),
            ("hidden_dim", self.hidden_dim >= 1, ">= 1"),
            ("blocks", self.blocks >= 1, ">= 1"),
            ("train_timesteps", 2 <= self.train_timesteps <= 10_000, "2..10000"),
            ("action_low", len(low) == n and all(map(math.isfinite, low)), f"{n} finite values"),
            ("action_high", len(high) == n and all(map(math.isfinite, high)), f"{n} finite"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(
                    f"PolicyConfig.{name}: expected {expected}, got {getattr(self, name)!r}"
                )
        if any(h < lo for lo, h in zip(low, high, strict=True)):
            raise ValueError(f"PolicyConfig: action_high {high} below action_low {low}")

    @property
    def action_dim(self) -> int:
        return len(action_indices(self.action_space))

    @property
    def flat_dim(self) -> int:
        return self.horizon * self.action_dim

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["channels"] = list(self.channels)
        return {"format": POLICY_FORMAT, "format_version": POLICY_FORMAT_VERSION, **d}

    @classmethod
    def from_json(cls, data: Any, source: str) -> PolicyConfig:
        """Raises :class:`PolicyFolderError` naming ``source`` and the field."""
        if not isinstance(data, dict):
            raise PolicyFolderError(f"{source}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") != POLICY_FORMAT:
            raise PolicyFolderError(
                f"{source}: format is {data.get('format')!r}, expected {POLICY_FORMAT!r}"
            )
        if data.get("format_version") != POLICY_FORMAT_VERSION:
            raise PolicyFolderError(
                f"{source}: format_version is {data.get('format_version')!r}, this reader knows "
                f"{POLICY_FORMAT_VERSION}"
            )
        known = {f.name for f in dataclasses.fields(cls)}
        body = {k: v for k, v in data.items() if k not in ("format", "format_version")}
        unknown = sorted(set(body) - known)
        if unknown:
            raise PolicyFolderError(f"{source}: unknown field(s) {unknown}; known: {sorted(known)}")
        try:
            return cls(**body)
        except (TypeError, ValueError) as e:
            raise PolicyFolderError(f"{source}: {e}") from None


#: Named sizes: ``tiny`` for tests (trains in seconds), ``small`` for the baseline.
POLICY_PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {"channels": (8, 16, 16, 32), "feature_dim": 64, "hidden_dim": 64, "blocks": 1},
    "small": {},
}


# ---------------------------------------------------------------------------- networks


class ImageEncoder(nn.Module):
    """Stride-2 convolutions, a 4x4 average pool (keeps where things are), one linear layer."""

    def __init__(self, channels: tuple[int, ...], feature_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, 2, 1), nn.GroupNorm(math.gcd(8, c), c), nn.SiLU()]
            c_in = c
        self.conv = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(4), nn.Flatten())
        self.fc = nn.Linear(c_in * 16, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.silu(self.fc(self.conv(x)))


class FiLMBlock(nn.Module):
    def __init__(self, hidden: int, cond: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(hidden)
        self.film = nn.Linear(cond, 2 * hidden)
        self.fc1, self.fc2 = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)

    def forward(self, h: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(c).chunk(2, dim=-1)
        x = self.norm(h) * (1 + scale) + shift
        return h + self.fc2(F.silu(self.fc1(F.silu(x))))


class Denoiser(nn.Module):
    """Noise prediction for the flat action, FiLM-conditioned on (image feature, timestep)."""

    def __init__(self, flat_dim: int, feature_dim: int, hidden: int, blocks: int) -> None:
        super().__init__()
        self.t_dim = 64
        self.t_mlp = nn.Sequential(
            nn.Linear(self.t_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden)
        )
        self.inp = nn.Linear(flat_dim, hidden)
        self.blocks = nn.ModuleList(FiLMBlock(hidden, feature_dim + hidden) for _ in range(blocks))
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.SiLU(), nn.Linear(hidden, flat_dim))

    def forward(self, a: torch.Tensor, t: torch.Tensor, feature: torch.Tensor) -> torch.Tensor:
        half = self.t_dim // 2
        freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, dtype=torch.float32) / half)
        angles = t.float()[:, None] * freqs[None]
        c = torch.cat([feature, self.t_mlp(torch.cat([angles.sin(), angles.cos()], -1))], -1)
        h = self.inp(a)
        for block in self.blocks:
            h = block(h, c)
        out: torch.Tensor = self.out(h)
        return out


# ---------------------------------------------------------------------------- the policy


def check_rgb(rgb: Any, where: str = "rgb") -> np.ndarray:
    """An HxWx3 image (uint8, or finite numbers in 0..255) as uint8; ValueError otherwise."""
    if not isinstance(rgb, np.ndarray):
        raise ValueError(f"{where}: expected an HxWx3 numpy image, got {type(rgb).__name__}")
    if rgb.size == 0:
        raise ValueError(f"{where}: the image is empty (shape {rgb.shape})")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{where}: expected an HxWx3 RGB image, got shape {rgb.shape}")
    if rgb.dtype == np.uint8:
        return rgb
    if not np.issubdtype(rgb.dtype, np.number) or not np.all(np.isfinite(rgb)):
        raise ValueError(f"{where}: the image holds NaN, inf or non-numbers (dtype {rgb.dtype})")
    return np.clip(rgb, 0, 255).astype(np.uint8)


def images_to_tensor(images: list[np.ndarray], size: int) -> torch.Tensor:
    """uint8 HxWx3 images -> a (B, 3, size, size) uint8 tensor (area when shrinking)."""
    out = []
    for i, rgb in enumerate(images):
        rgb = check_rgb(rgb, f"images[{i}]")
        if rgb.shape[:2] != (size, size):
            shrink = size * size < rgb.shape[0] * rgb.shape[1]
            rgb = cv2.resize(
                rgb, (size, size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            )
        out.append(torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1))
    return torch.stack(out)


class PoseDiffusionPolicy(nn.Module):
    """``policy.act(rgb, steps=10, generator=g)`` -> the next ``horizon`` actions (H, D)."""

    action_center: torch.Tensor  # (flat,) the normalisation, from the config
    action_half: torch.Tensor

    def __init__(self, config: PolicyConfig, seed: int = 0) -> None:
        super().__init__()
        self.config = config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.encoder = ImageEncoder(config.channels, config.feature_dim)
            self.denoiser = Denoiser(
                config.flat_dim, config.feature_dim, config.hidden_dim, config.blocks
            )
        low = torch.tensor(config.action_low, dtype=torch.float32)
        high = torch.tensor(config.action_high, dtype=torch.float32)
        self.register_buffer("action_center", (low + high) / 2, persistent=False)
        self.register_buffer(
            "action_half", ((high - low) / 2).clamp_min(_EPS_RANGE), persistent=False
        )
        self.train_scheduler: Any = DDPMScheduler(**self._schedule())

    def _schedule(self) -> dict[str, Any]:
        c = self.config
        return {
            "num_train_timesteps": c.train_timesteps,
            "beta_schedule": c.beta_schedule,
            "clip_sample": True,  # normalised actions live in [-1, 1]
            "prediction_type": "epsilon",
        }

    def _features(self, images_u8: torch.Tensor) -> torch.Tensor:
        return self.encoder(images_u8.float() / 127.5 - 1.0)

    def loss(
        self, images_u8: torch.Tensor, actions: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        """DDPM noise-prediction MSE for (B, 3, S, S) uint8 images and (B, H, D) actions."""
        b = images_u8.shape[0]
        a0 = (actions.reshape(b, -1).float() - self.action_center) / self.action_half
        noise = torch.randn(a0.shape, generator=generator)
        t = torch.randint(0, self.config.train_timesteps, (b,), generator=generator)
        a_t = self.train_scheduler.add_noise(a0, noise, t)
        return F.mse_loss(self.denoiser(a_t, t, self._features(images_u8)), noise)

    @torch.no_grad()
    def sample(
        self, images_u8: torch.Tensor, steps: int = 10, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """(B, H, D) actions for (B, 3, S, S) uint8 images: DDIM (eta 0) in ``steps`` steps."""
        if not 1 <= steps <= self.config.train_timesteps:
            raise ValueError(
                f"sample_steps: expected 1..{self.config.train_timesteps}, got {steps}"
            )
        b = images_u8.shape[0]
        feature = self._features(images_u8)
        scheduler: Any = DDIMScheduler(**self._schedule())  # per call: set_timesteps keeps state
        scheduler.set_timesteps(steps)
        a = torch.randn((b, self.config.flat_dim), generator=generator)
        for t in scheduler.timesteps:
            eps = self.denoiser(a, t.expand(b), feature)
            a = scheduler.step(eps, t, a, eta=0.0).prev_sample
        actions = a * self.action_half + self.action_center
        return actions.reshape(b, self.config.horizon, self.config.action_dim)

    def act(
        self, rgb: np.ndarray, steps: int = 10, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """The next ``horizon`` actions (H, D) for one HxWx3 image (resized to the model's)."""
        images = images_to_tensor([check_rgb(rgb)], self.config.image_size)
        was_training = self.training
        self.eval()
        try:
            out = self.sample(images, steps, generator)[0].double().numpy()
        finally:
            self.train(was_training)
        if not np.all(np.isfinite(out)):
            raise ValueError(f"pose-diffusion: the policy sampled a non-finite action {out}")
        return out

    # ------------------------------------------------------------------------ the folder

    def save(self, folder: str | Path) -> Path:
        """Write ``config.json`` and ``model.safetensors`` (atomically replacing ``folder``)."""
        folder = Path(folder)
        tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        state = {k: v.detach().contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(tmp / WEIGHTS))
        os.chmod(tmp / WEIGHTS, 0o644)  # safetensors writes 0600; the folder is shared
        (tmp / CONFIG_JSON).write_text(json.dumps(self.config.to_json(), indent=1) + "\n")
        old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
        if folder.exists():
            folder.rename(old)
        tmp.rename(folder)
        shutil.rmtree(old, ignore_errors=True)
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> PoseDiffusionPolicy:
        """Read a folder written by :meth:`save`; :class:`PolicyFolderError` names the file."""
        folder = Path(folder).expanduser()
        if not folder.is_dir():
            raise PolicyFolderError(f"pose-diffusion model folder {str(folder)!r} does not exist")
        cfg_path, w_path = folder / CONFIG_JSON, folder / WEIGHTS
        if not cfg_path.is_file():
            raise PolicyFolderError(f"{cfg_path}: missing (not a pose-diffusion model folder)")
        try:
            data = json.loads(cfg_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise PolicyFolderError(f"{cfg_path}: not readable JSON ({e})") from None
        config = PolicyConfig.from_json(data, str(cfg_path))
        if not w_path.is_file():
            raise PolicyFolderError(f"{w_path}: missing (the weights)")
        try:
            state = load_file(str(w_path))
        except Exception as e:  # safetensors raises its own error types for a torn file
            raise PolicyFolderError(f"{w_path}: not readable safetensors ({e})") from None
        policy = cls(config)
        want = policy.state_dict()
        missing = sorted(set(want) - set(state))
        unexpected = sorted(set(state) - set(want))
        shapes = [k for k in want if k in state and state[k].shape != want[k].shape]
        if missing or unexpected or shapes:
            raise PolicyFolderError(
                f"{w_path}: does not match {cfg_path.name}: missing {missing[:5]}, "
                f"unexpected {unexpected[:5]}, other shapes {shapes[:5]}"
            )
        policy.load_state_dict(state)
        policy.eval()
        return policy
