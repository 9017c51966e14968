"""A model folder on disk: saving (``save_pretrained`` plus our manifest), reading the
manifest, choosing the device and dtype, loading offline."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from i2s_flight.foresight.model_config import (
    MANIFEST,
    MANIFEST_FORMAT,
    MANIFEST_VERSION,
    PIPELINE_PARTS,
    ModelFolderError,
    ModelInfo,
    model_config,
    unet_in_channels,
)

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
