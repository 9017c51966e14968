"""The ip2p models' configs by name (:data:`MODEL_CONFIGS`), the scheduler configs, the
manifest's :class:`ModelInfo`, and the UNet's input channels. Light: no torch."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

MANIFEST = "i2s_model.json"
MANIFEST_FORMAT = "i2s-ip2p"
MANIFEST_VERSION = 1
LATENT_CHANNELS = 4
PIPELINE_PARTS = ("unet", "vae", "text_encoder", "tokenizer", "scheduler")

# Whole words that get one token each (see build_tokenizer); anything else falls back to bytes.
TOKENIZER_WORDS = (
    "a", "the", "to", "and", "of", "in", "on", "through", "cross", "door", "doorway", "go",
    "fly", "move", "reach", "pick", "place", "grasp", "put", "stack", "sort", "shape", "cube",
    "block", "target", "red", "green", "blue", "yellow", "left", "right", "up", "down",
)  # fmt: skip


class ModelFolderError(ValueError):
    """A model folder is missing, incomplete or inconsistent (the message names the path and
    what is missing or wrong)."""


@dataclass(frozen=True)
class ModelConfig:
    """An architecture by name. ``image_size``: the default square size in pixels;
    ``unet`` / ``vae``: keyword arguments of ``UNet2DConditionModel`` / ``AutoencoderKL``
    (``in_channels`` and ``sample_size`` are filled in by :func:`build_pipeline`);
    ``text``: keyword arguments of ``CLIPTextConfig`` (vocabulary and special ids come from
    the tokenizer); ``max_prompt_tokens``: the tokenizer's ``model_max_length``."""

    name: str
    image_size: int
    unet: Mapping[str, Any]
    vae: Mapping[str, Any]
    text: Mapping[str, Any]
    max_prompt_tokens: int = 77

    @property
    def vae_scale_factor(self) -> int:
        return 2 ** (len(self.vae["block_out_channels"]) - 1)


MODEL_CONFIGS: dict[str, ModelConfig] = {
    # ~1.7 M parameters (diffusers' fast-test UNet); the VAE downsamples 8x so 256 px stays
    # cheap (32x32 latents). For tests and smoke runs.
    "tiny": ModelConfig(
        name="tiny",
        image_size=64,
        unet=dict(
            block_out_channels=(32, 64),
            layers_per_block=2,
            down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
            cross_attention_dim=32,
        ),
        vae=dict(
            block_out_channels=(8, 16, 32, 32),
            down_block_types=("DownEncoderBlock2D",) * 4,
            up_block_types=("UpDecoderBlock2D",) * 4,
            layers_per_block=1,
            norm_num_groups=8,
        ),
        text=dict(
            hidden_size=32,
            intermediate_size=37,
            num_attention_heads=4,
            num_hidden_layers=5,
            projection_dim=32,
        ),
    ),
    # ~8 M parameters, trainable on a CPU at 64-128 px; the VAE downsamples 4x (16x16 latents
    # at 64 px, 32x32 at 128 px).
    "small": ModelConfig(
        name="small",
        image_size=96,
        unet=dict(
            block_out_channels=(64, 128, 128),
            layers_per_block=1,
            down_block_types=("DownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"),
            cross_attention_dim=64,
            attention_head_dim=8,
        ),
        vae=dict(
            block_out_channels=(32, 64, 64),
            down_block_types=("DownEncoderBlock2D",) * 3,
            up_block_types=("UpDecoderBlock2D",) * 3,
            layers_per_block=1,
            norm_num_groups=16,
        ),
        text=dict(
            hidden_size=64,
            intermediate_size=128,
            num_attention_heads=4,
            num_hidden_layers=4,
            projection_dim=64,
        ),
    ),
}

# The scheduler saved with a built model (InstructPix2Pix's release uses Euler ancestral,
# with Stable Diffusion's noise schedule); others by name via make_scheduler.
SCHEDULER_CONFIG: dict[str, Any] = dict(
    num_train_timesteps=1000,
    beta_start=0.00085,
    beta_end=0.012,
    beta_schedule="scaled_linear",
    prediction_type="epsilon",
    steps_offset=1,
)
SCHEDULERS: dict[str, str] = {
    "euler_ancestral": "EulerAncestralDiscreteScheduler",
    "euler": "EulerDiscreteScheduler",
    "ddim": "DDIMScheduler",
    "ddpm": "DDPMScheduler",
    "dpm_multistep": "DPMSolverMultistepScheduler",
    "unipc": "UniPCMultistepScheduler",
}


@dataclass(frozen=True)
class ModelInfo:
    """The manifest ``i2s_model.json`` of a model folder. ``image_size``: the square size in
    pixels the model was trained at (observations are resized to it); ``prompt``: the prompt
    used in training ("" if none)."""

    config: str
    n_aux_views: int = 0
    image_size: int = 64
    prompt: str = ""
    format: str = MANIFEST_FORMAT
    version: int = MANIFEST_VERSION
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.n_aux_views, int) and self.n_aux_views >= 0):
            raise ValueError(
                f"ModelInfo.n_aux_views: expected an int >= 0, got {self.n_aux_views!r}"
            )
        if not (isinstance(self.image_size, int) and 8 <= self.image_size <= 4096):
            raise ValueError(
                f"ModelInfo.image_size: expected an int in 8..4096, got {self.image_size!r}"
            )
        if not isinstance(self.prompt, str):
            raise ValueError(f"ModelInfo.prompt: expected a str, got {type(self.prompt).__name__}")


def model_config(name: str) -> ModelConfig:
    try:
        return MODEL_CONFIGS[name]
    except KeyError:
        raise KeyError(
            f"unknown model config {name!r}; known: {', '.join(MODEL_CONFIGS)}"
        ) from None


def unet_in_channels(n_aux_views: int, latent_channels: int = LATENT_CHANNELS) -> int:
    """UNet input channels for a model with ``n_aux_views`` auxiliary views: noisy latents,
    the main view and each auxiliary view, ``latent_channels`` each."""
    if n_aux_views < 0:
        raise ValueError(f"n_aux_views: expected >= 0, got {n_aux_views}")
    return latent_channels * (2 + n_aux_views)
