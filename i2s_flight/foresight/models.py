"""InstructPix2Pix models for the ``ip2p`` foresight: configs by name, building, saving, loading.

Everything here works offline (HF_HUB_OFFLINE=1): models are built from configs and loaded
from local folders with diffusers' own loading code (``from_pretrained(dir,
local_files_only=True)``); the CLIP tokenizer is written by code (:func:`build_tokenizer`).

A model folder is what ``save_pretrained`` writes (``model_index.json``, ``unet/``, ``vae/``,
``text_encoder/``, ``tokenizer/``, ``scheduler/``) plus our manifest ``i2s_model.json``
(:class:`ModelInfo`: config name, number of auxiliary views, image size, training prompt).

The UNet's input channels, in order (see :mod:`i2s_flight.foresight.multiview`)::

    [noisy latents (4) | main view (4) | aux view 1 (4) | ... | aux view N (4)]

so ``in_channels = 8 + 4 * n_aux_views`` (:func:`unet_in_channels`).

A model built here is random: its VAE too. Training must teach the VAE to reconstruct
(or start from a trained one) before the denoiser's latents decode to anything useful.

torch, diffusers and transformers are imported inside the functions, so importing this
module (for :data:`MODEL_CONFIGS` or :func:`read_manifest`) stays light.

Where the parts are: configs and the manifest's fields in
:mod:`~i2s_flight.foresight.model_config`, the tokenizer in
:mod:`~i2s_flight.foresight.model_tokenizer`, building in
:mod:`~i2s_flight.foresight.model_build`, saving and loading in
:mod:`~i2s_flight.foresight.model_folder`; this module re-exports them.
"""

from __future__ import annotations

from i2s_flight.foresight.model_build import build_pipeline, make_scheduler, widen_conv_in
from i2s_flight.foresight.model_config import (
    LATENT_CHANNELS,
    MANIFEST,
    MANIFEST_FORMAT,
    MANIFEST_VERSION,
    MODEL_CONFIGS,
    PIPELINE_PARTS,
    SCHEDULER_CONFIG,
    SCHEDULERS,
    TOKENIZER_WORDS,
    ModelConfig,
    ModelFolderError,
    ModelInfo,
    model_config,
    unet_in_channels,
)
from i2s_flight.foresight.model_folder import (
    load_model,
    read_manifest,
    resolve_device,
    resolve_dtype,
    save_model,
    write_manifest,
)
from i2s_flight.foresight.model_tokenizer import build_tokenizer, tokenizer_files, write_tokenizer

# The public names, wherever they live; callers import them from here.
__all__ = [
    "LATENT_CHANNELS",
    "MANIFEST",
    "MANIFEST_FORMAT",
    "MANIFEST_VERSION",
    "MODEL_CONFIGS",
    "ModelConfig",
    "ModelFolderError",
    "ModelInfo",
    "PIPELINE_PARTS",
    "SCHEDULERS",
    "SCHEDULER_CONFIG",
    "TOKENIZER_WORDS",
    "build_pipeline",
    "build_tokenizer",
    "load_model",
    "make_scheduler",
    "model_config",
    "read_manifest",
    "resolve_device",
    "resolve_dtype",
    "save_model",
    "tokenizer_files",
    "unet_in_channels",
    "widen_conv_in",
    "write_manifest",
    "write_tokenizer",
]
