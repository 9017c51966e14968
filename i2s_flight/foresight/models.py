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
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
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


# ---------------------------------------------------------------------------- tokenizer


def _bytes_to_unicode() -> dict[int, str]:
    """GPT-2 / CLIP's reversible map from bytes to printable characters."""
    bs = [
        *range(ord("!"), ord("~") + 1),
        *range(ord("¡"), ord("¬") + 1),
        *range(ord("®"), ord("ÿ") + 1),
    ]
    cs = list(bs)
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return {b: chr(c) for b, c in zip(bs, cs, strict=True)}


def tokenizer_files(
    words: tuple[str, ...] = TOKENIZER_WORDS,
) -> tuple[dict[str, int], list[tuple[str, str]]]:
    """A byte-level CLIP vocabulary and its merges: ids 0-255 are the bytes inside a word,
    256-511 the bytes ending a word (``</w>``), then one merge per step of spelling each of
    ``words`` left to right (so each becomes one token), then ``<|startoftext|>`` and
    ``<|endoftext|>``."""
    chars = [_bytes_to_unicode()[b] for b in range(256)]
    vocab = {c: i for i, c in enumerate(chars)}
    vocab.update({c + "</w>": 256 + i for i, c in enumerate(chars)})
    merges: list[tuple[str, str]] = []
    for word in words:
        symbols = [chars[b] for b in word.lower().encode("utf-8")]
        symbols[-1] += "</w>"
        left = symbols[0]
        for right in symbols[1:]:
            pair = (left, right)
            if left + right not in vocab:
                merges.append(pair)
                vocab[left + right] = len(vocab)
            left = left + right
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    return vocab, merges


def write_tokenizer(directory: str | Path, max_prompt_tokens: int = 77) -> Path:
    """Write ``vocab.json``, ``merges.txt`` and ``tokenizer_config.json`` for a CLIP tokenizer
    into ``directory`` (created if needed); returns it."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    vocab, merges = tokenizer_files()
    (d / "vocab.json").write_text(json.dumps(vocab, ensure_ascii=False), encoding="utf-8")
    lines = ["#version: 0.2", *(f"{a} {b}" for a, b in merges)]
    (d / "merges.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    config = {"tokenizer_class": "CLIPTokenizer", "model_max_length": max_prompt_tokens}
    (d / "tokenizer_config.json").write_text(json.dumps(config), encoding="utf-8")
    return d


def build_tokenizer(max_prompt_tokens: int = 77) -> Any:
    """Our byte-level ``CLIPTokenizer``: files written by :func:`write_tokenizer`, loaded with
    ``CLIPTokenizer.from_pretrained(dir, local_files_only=True)``. No download."""
    from transformers import CLIPTokenizer

    with tempfile.TemporaryDirectory(prefix="i2s-tokenizer-") as tmp:
        return CLIPTokenizer.from_pretrained(
            str(write_tokenizer(tmp, max_prompt_tokens)), local_files_only=True
        )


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


# ---------------------------------------------------------------------------- saving, loading


def save_model(
    pipe: Any,
    directory: str | Path,
    *,
    prompt: str | None = None,
    image_size: int | None = None,
    config_name: str | None = None,
) -> Path:
    """Write ``pipe`` (``save_pretrained``, safetensors) and its manifest ``i2s_model.json``
    into ``directory``. The manifest comes from ``pipe.i2s_info`` (set by
    :func:`build_pipeline` / :func:`load_model`), with the keyword arguments overriding it;
    ``n_aux_views`` is always read from the UNet. Returns the folder."""
    from i2s_flight.foresight.multiview import n_aux_views_of

    old: ModelInfo | None = getattr(pipe, "i2s_info", None)
    name = config_name or (old.config if old else None)
    if name is None:
        raise ValueError("save_model: pipe has no i2s_info; pass config_name= (and image_size=)")
    size = image_size or (old.image_size if old else None) or model_config(name).image_size
    info = ModelInfo(
        config=name,
        n_aux_views=n_aux_views_of(pipe.unet, pipe.vae),
        image_size=int(size),
        prompt=prompt if prompt is not None else (old.prompt if old else ""),
        extra=dict(old.extra) if old else {},
    )
    d = Path(directory)
    pipe.save_pretrained(str(d))
    write_manifest(d, info)
    pipe.i2s_info = info
    return d


def write_manifest(directory: str | Path, info: ModelInfo) -> Path:
    import diffusers

    path = Path(directory) / MANIFEST
    data = asdict(info)
    data["unet_in_channels"] = unet_in_channels(info.n_aux_views)
    data["channel_order"] = "noisy latents, main view, aux views 1..N (4 each)"
    data["diffusers"] = diffusers.__version__
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return path


def read_manifest(directory: str | Path) -> ModelInfo:
    """The :class:`ModelInfo` of a model folder, after checking (without torch) that the
    folder, its manifest and the pipeline's parts are there. Raises
    :class:`ModelFolderError` naming the path and what is missing or wrong."""
    d = Path(directory)
    if not d.is_dir():
        raise ModelFolderError(f"model folder {str(d)!r} does not exist or is not a folder")
    path = d / MANIFEST
    if not path.is_file():
        inner = d / "model" / MANIFEST  # a training run's folder: its model is in model/
        hint = (
            f"; it is a training run's folder: the model is {str(d / 'model')!r}"
            if inner.is_file()
            else " (write it with save_model)"
        )
        raise ModelFolderError(f"model folder {str(d)!r} has no {MANIFEST}{hint}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelFolderError(f"{str(path)!r}: not valid JSON ({e})") from e
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ModelFolderError(f"{str(path)!r}: format is {got!r}, expected {MANIFEST_FORMAT!r}")
    if data.get("version") != MANIFEST_VERSION:
        raise ModelFolderError(
            f"{str(path)!r}: version {data.get('version')!r}, this code reads {MANIFEST_VERSION}"
        )
    known = {"config", "n_aux_views", "image_size", "prompt", "format", "version", "extra"}
    if "config" not in data:
        raise ModelFolderError(f"{str(path)!r}: no 'config' field")
    try:
        info = ModelInfo(**{k: v for k, v in data.items() if k in known})
    except (TypeError, ValueError) as e:
        raise ModelFolderError(f"{str(path)!r}: {e}") from e
    missing = [p for p in ("model_index.json", *PIPELINE_PARTS) if not (d / p).exists()]
    if missing:
        raise ModelFolderError(
            f"model folder {str(d)!r} is incomplete: missing {', '.join(missing)} "
            "(write it with save_model / save_pretrained)"
        )
    return info


def resolve_device(device: str = "auto") -> str:
    """``"auto"``: ``"cuda"`` when a GPU is there, else ``"cpu"``; anything else as given."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def resolve_dtype(dtype: Any = "auto", device: str = "cpu") -> Any:
    """``"auto"``: float16 on CUDA, float32 elsewhere; a name ("float16", "bfloat16",
    "float32") or a ``torch.dtype`` as given."""
    import torch

    if dtype == "auto":
        return torch.float16 if str(device).startswith("cuda") else torch.float32
    if isinstance(dtype, torch.dtype):
        return dtype
    named = {"float16": torch.float16, "fp16": torch.float16, "bfloat16": torch.bfloat16,
             "bf16": torch.bfloat16, "float32": torch.float32, "fp32": torch.float32}  # fmt: skip
    try:
        return named[str(dtype)]
    except KeyError:
        raise ValueError(
            f"dtype: expected 'auto', one of {sorted(named)} or a torch.dtype, got {dtype!r}"
        ) from None


def load_model(directory: str | Path, device: str = "auto", dtype: Any = "auto") -> Any:
    """Load a folder written by :func:`save_model` with
    ``MultiViewInstructPix2PixPipeline.from_pretrained(dir, local_files_only=True)``, on
    ``device`` in ``dtype`` (see :func:`resolve_device`, :func:`resolve_dtype`).
    ``pipe.i2s_info`` holds the manifest. Raises :class:`ModelFolderError` for a missing or
    inconsistent folder."""
    from i2s_flight.foresight.multiview import MultiViewInstructPix2PixPipeline, n_aux_views_of

    # 1. The manifest and the parts, checked before any weights are read.
    d = Path(directory)
    info = read_manifest(d)
    dev = resolve_device(device)
    torch_dtype = resolve_dtype(dtype, dev)
    # 2. diffusers' own loading code, local files only.
    try:
        pipe = MultiViewInstructPix2PixPipeline.from_pretrained(
            str(d),
            local_files_only=True,
            dtype=torch_dtype,
            low_cpu_mem_usage=False,
            safety_checker=None,
            feature_extractor=None,
            requires_safety_checker=False,
        )
    except (OSError, ValueError) as e:
        raise ModelFolderError(f"model folder {str(d)!r}: cannot load the pipeline: {e}") from e
    # 3. The manifest must describe these weights.
    n_aux = n_aux_views_of(pipe.unet, pipe.vae)
    if n_aux != info.n_aux_views:
        raise ModelFolderError(
            f"model folder {str(d)!r}: {MANIFEST} says n_aux_views={info.n_aux_views} but the "
            f"UNet has {pipe.unet.config.in_channels} input channels ({n_aux} auxiliary views)"
        )
    pipe = pipe.to(dev)
    pipe.set_progress_bar_config(disable=True)
    pipe.i2s_info = info
    return pipe
