"""Building an ip2p pipeline from a config (random weights), the scheduler by name, and
widening ``conv_in`` for more auxiliary views."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from i2s_flight.foresight.model_config import (
    LATENT_CHANNELS,
    SCHEDULER_CONFIG,
    SCHEDULERS,
    ModelInfo,
    model_config,
    unet_in_channels,
)
from i2s_flight.foresight.model_tokenizer import build_tokenizer

# ---------------------------------------------------------------------------- building


def make_scheduler(name: str, config: Mapping[str, Any] | None = None) -> Any:
    """A diffusers scheduler by name (:data:`SCHEDULERS`), from ``config`` (e.g. a
    pipeline's ``scheduler.config``) or :data:`SCHEDULER_CONFIG`."""
    import diffusers

    try:
        cls = getattr(diffusers, SCHEDULERS[name])
    except KeyError:
        raise KeyError(f"unknown scheduler {name!r}; known: {', '.join(SCHEDULERS)}") from None
    return cls.from_config(dict(config if config is not None else SCHEDULER_CONFIG))


def build_pipeline(
    config_name: str,
    n_aux_views: int = 0,
    seed: int = 0,
    *,
    image_size: int | None = None,
    prompt: str = "",
) -> Any:
    """A randomly initialised :class:`~i2s_flight.foresight.multiview.MultiViewInstructPix2PixPipeline`
    built from the config ``config_name`` (:data:`MODEL_CONFIGS`), on the CPU in float32,
    with ``8 + 4 * n_aux_views`` UNet input channels. The same seed gives the same weights
    (the global torch RNG is left as it was). ``pipe.i2s_info`` holds its :class:`ModelInfo`
    (``image_size`` defaults to the config's)."""
    import torch
    from diffusers import AutoencoderKL, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    from i2s_flight.foresight.multiview import MultiViewInstructPix2PixPipeline

    cfg = model_config(config_name)
    size = cfg.image_size if image_size is None else int(image_size)
    if size % cfg.vae_scale_factor:
        raise ValueError(
            f"build_pipeline: image_size {size} is not a multiple of the VAE's "
            f"downsampling factor {cfg.vae_scale_factor} (config {config_name!r})"
        )
    info = ModelInfo(config=cfg.name, n_aux_views=n_aux_views, image_size=size, prompt=prompt)
    tokenizer = build_tokenizer(cfg.max_prompt_tokens)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        unet = UNet2DConditionModel(
            in_channels=unet_in_channels(n_aux_views),
            out_channels=LATENT_CHANNELS,
            sample_size=size // cfg.vae_scale_factor,
            **dict(cfg.unet),
        )
        vae = AutoencoderKL(
            in_channels=3,
            out_channels=3,
            latent_channels=LATENT_CHANNELS,
            sample_size=size,
            **dict(cfg.vae),
        )
        text_config = CLIPTextConfig(
            vocab_size=len(tokenizer),
            max_position_embeddings=cfg.max_prompt_tokens,
            bos_token_id=tokenizer.bos_token_id,
            eos_token_id=tokenizer.eos_token_id,
            pad_token_id=tokenizer.pad_token_id,
            **dict(cfg.text),
        )
        text_encoder = CLIPTextModel(text_config)
    pipe: Any = MultiViewInstructPix2PixPipeline(
        vae=vae,
        text_encoder=text_encoder,
        tokenizer=tokenizer,
        unet=unet,
        scheduler=make_scheduler("euler_ancestral"),
        safety_checker=None,
        feature_extractor=None,
        requires_safety_checker=False,
    )
    pipe.set_progress_bar_config(disable=True)
    pipe.i2s_info = info
    return pipe


def widen_conv_in(unet: Any, new_in_channels: int) -> Any:
    """Give ``unet.conv_in`` ``new_in_channels`` inputs, in place: the old weights are copied
    into the first channels, the new ones start at zero (so the output is unchanged whatever
    the new channels hold), and ``unet.config.in_channels`` follows. Returns ``unet``.
    E.g. a single-view model to one with N auxiliary views: ``unet_in_channels(N)``."""
    import torch

    old = unet.conv_in
    if new_in_channels == old.in_channels:
        return unet
    if new_in_channels < old.in_channels:
        raise ValueError(
            f"widen_conv_in: conv_in has {old.in_channels} input channels; cannot narrow it "
            f"to {new_in_channels}"
        )
    new = torch.nn.Conv2d(
        new_in_channels,
        old.out_channels,
        kernel_size=old.kernel_size,
        stride=old.stride,
        padding=old.padding,
        bias=old.bias is not None,
        device=old.weight.device,
        dtype=old.weight.dtype,
    )
    with torch.no_grad():
        new.weight.zero_()
        new.weight[:, : old.in_channels] = old.weight
        if old.bias is not None and new.bias is not None:
            new.bias.copy_(old.bias)
    unet.conv_in = new
    unet.register_to_config(in_channels=new_in_channels)
    return unet
