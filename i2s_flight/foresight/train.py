"""Fine-tuning the ``ip2p`` foresight: diffusers' ``train_instruct_pix2pix`` recipe on a
foresight dataset folder (docs/datasets.md), written for one process and one device.

``train_foresight(TrainConfig(data=DIR, out=OUT, ...))`` (or ``i2s-flight train-foresight``):

1. **Model.** ``init``: a folder written by :func:`~i2s_flight.foresight.models.save_model`
   (:func:`~i2s_flight.foresight.models.load_model`); if the data has more auxiliary views
   than the model, ``conv_in`` is widened with zero-initialised new channels
   (:func:`~i2s_flight.foresight.models.widen_conv_in`), so the model starts out ignoring
   them. Without ``init``: a random model built from ``config`` ("tiny", "small") with the
   project's own tokenizer (:func:`~i2s_flight.foresight.models.build_pipeline`).
2. **VAE phase** (``vae_steps``; default :data:`DEFAULT_VAE_STEPS` from scratch, 0 with
   ``init``). A random VAE decodes nothing meaningful, so a model trained from scratch
   first trains its whole VAE (encoder and decoder) as an autoencoder on every image of
   the dataset (all views, inputs and targets): L1 reconstruction plus ``kl_weight`` x KL,
   the per-pixel form of latent diffusion's ``1e-6`` weighting (no perceptual or GAN loss,
   so reconstructions are blurrier than Stable Diffusion's). Then its ``scaling_factor`` is
   set to ``1 / std`` of the latents on the data (as Stable Diffusion's 0.18215 was found)
   and the VAE is frozen.
3. **UNet phase** (``steps``; the paper's recipe by default). Per micro-batch, as in
   diffusers' script:

   - target latents = VAE sample of the target frame x ``scaling_factor``;
   - condition = ``cat([main input, aux inputs...])`` latents, the distribution's mode,
     unscaled (:func:`~i2s_flight.foresight.multiview.encode_condition_latents`);
   - ``t ~ U{0 .. num_train_timesteps - 1}``, noise ~ N(0, 1), DDPM ``add_noise``;
   - conditioning dropout ``q``: ``r < 2q`` replaces the prompt by the empty prompt's
     embedding, ``q <= r < 3q`` zeroes the whole image condition (all views);
   - loss = MSE between the UNet's output and the noise (epsilon; the velocity for a
     ``v_prediction`` scheduler).

   AdamW on the UNet only (the text encoder and the VAE stay frozen; the text encoder of a
   model from scratch is random but still tells prompts apart), linear warm-up then constant
   (or cosine), gradient accumulation, gradient-norm clipping. On CUDA, mixed precision:
   ``torch.autocast`` in float16 with a ``GradScaler``, or bfloat16; weights stay float32.
   The VAE being frozen, each image's latent distribution is computed once and kept
   (``cache_latents``); a sample is still drawn from it every time.
4. **Checkpoints** every ``checkpoint_every`` steps and at the end:
   ``OUT/checkpoints/<phase>-<step>/`` holds the model folder (``save_model``) and
   ``trainer_state.pt`` (optimiser, LR schedule, grad scaler, step). ``resume=True`` goes on
   from the latest one. Every random draw of micro-batch ``m`` (data order, noise, ``t``,
   dropout) comes from generators seeded with ``(seed, phase, m)``, so a resumed run
   continues the very loss curve an uninterrupted run would have drawn.
5. **Validation** every ``validate_every`` steps: subgoals for ``validation_samples`` fixed
   pairs, saved as ``OUT/validation/unet-<step>.png`` (a row per pair: input | aux inputs |
   target | generated), and their photometric error to the target in ``OUT/loss.jsonl``.
6. **Outputs.** ``OUT/loss.jsonl`` (a line per optimiser step and per validation),
   ``OUT/model/`` (the final model: ``IP2PForesight(OUT / "model")`` loads it),
   ``OUT/train_config.json``.

Where the parts are: the config, report and file names in
:mod:`~i2s_flight.foresight.train_config`; the data, model, optimisers, losses and one
optimiser step in :mod:`~i2s_flight.foresight.train_steps`; checkpoint names, the loss log,
image/tensor helpers and the progress bar in :mod:`~i2s_flight.foresight.train_io`; the
run (phases, calibration, validation, checkpoints, resume) here.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from i2s_flight.datasets.format import encode_png
from i2s_flight.foresight.train_config import (
    _CURVE_FIELDS,
    CHECKPOINTS,
    CONFIG_JSON,
    DEFAULT_VAE_STEPS,
    ENCODE_CHUNK,
    LOSS_JSONL,
    LR_SCHEDULES,
    MIXED_PRECISION,
    PHASES,
    STATE_FILE,
    STATE_VERSION,
    VALIDATION_IMAGE_GUIDANCE,
    VALIDATION_TEXT_GUIDANCE,
    TrainConfig,
    TrainError,
    TrainReport,
)
from i2s_flight.foresight.train_io import (
    _grid,
    _Progress,
    _save,
    _to_tensor,
    _to_uint8,
    _write_atomic_bytes,
    checkpoint_name,
    latest_checkpoint,
    list_checkpoints,
    read_loss_log,
    resolve_mixed_precision,
)
from i2s_flight.foresight.train_steps import _TrainerSteps

# The public names, wherever they live (train_config, train_io): callers import them here.
__all__ = [
    "CHECKPOINTS",
    "CONFIG_JSON",
    "DEFAULT_VAE_STEPS",
    "ENCODE_CHUNK",
    "LOSS_JSONL",
    "LR_SCHEDULES",
    "MIXED_PRECISION",
    "PHASES",
    "STATE_FILE",
    "STATE_VERSION",
    "VALIDATION_IMAGE_GUIDANCE",
    "VALIDATION_TEXT_GUIDANCE",
    "TrainConfig",
    "TrainError",
    "TrainReport",
    "checkpoint_name",
    "latest_checkpoint",
    "list_checkpoints",
    "read_loss_log",
    "resolve_mixed_precision",
    "train_foresight",
]

log = logging.getLogger(__name__)


class _Trainer(_TrainerSteps):
    """A run: the phases, VAE calibration, validation, checkpoints and resume."""

    def _calibrate_vae(self) -> None:
        """Set the VAE's ``scaling_factor`` to 1 / std of its latents on the data (up to 64
        images), then freeze it; the latent cache starts here."""
        from diffusers.models.autoencoders.vae import DiagonalGaussianDistribution

        vae = self.pipe.vae
        vae.eval()
        if self.vae_steps > 0:
            k = min(64, len(self.image_paths))
            gen = self._generator("calibrate", 0)
            samples = []
            with torch.no_grad():
                for i in range(0, k, self.vae_batch):
                    chunk = self.image_paths[i : min(k, i + self.vae_batch)]
                    with self._autocast():
                        moments = vae.encode(
                            _to_tensor([self._load(p) for p in chunk], self.device)
                        ).latent_dist.parameters
                    dist = DiagonalGaussianDistribution(moments.float())
                    samples.append(dist.sample(generator=gen))
            # One number for every process (each drew it alike; the mean keeps them equal).
            std = float(self.shard.mean(torch.cat(samples).std()))
            scaling = 1.0 / max(std, 1e-6)
            vae.register_to_config(scaling_factor=scaling)
            self._record(
                {
                    "phase": "calibration",
                    "event": "scaling_factor",
                    "scaling_factor": scaling,
                    "latent_std": std,
                    "step": self.vae_step,
                }
            )
            self._save_reconstructions()
        self.vae_calibrated = True
        self.latents.clear()

    # ------------------------------------------------------------ validation

    def _save_reconstructions(self) -> None:
        if not self.val_rows:
            return
        paths = [str(r.input_path) for r in self.val_rows]
        x = _to_tensor([self._load(p) for p in paths], self.device)
        with torch.no_grad(), self._autocast():
            z = self.pipe.vae.encode(x).latent_dist.mode()
            recon = self.pipe.vae.decode(z, return_dict=False)[0]
        grid = _grid([[a, b] for a, b in zip(_to_uint8(x), _to_uint8(recon), strict=True)])
        d = self.out / "validation"
        d.mkdir(parents=True, exist_ok=True)
        _write_atomic_bytes(d / f"{checkpoint_name('vae', self.vae_step)}.png", encode_png(grid))

    def _validate(self) -> dict[str, Any]:
        """Subgoals for the validation pairs; grid PNG and the photometric errors."""
        from i2s_flight.servo.photometric import photometric_error

        pipe = self.pipe
        pipe.unet.eval()
        rows_out, pe_gen, pe_input = [], [], []
        try:
            for k, row in enumerate(self.val_rows):
                main = self._load(row.input_path)
                aux = [self._load(row.aux_input_paths[v]) for v in self.aux_names]
                target = self._load(row.target_path)
                gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed + k)
                with torch.no_grad(), self._autocast():
                    out = pipe(
                        row.prompt,
                        image=main.astype(np.float32) / 255.0,
                        aux_images=[a.astype(np.float32) / 255.0 for a in aux],
                        num_inference_steps=self.cfg.validation_inference_steps,
                        guidance_scale=VALIDATION_TEXT_GUIDANCE,
                        image_guidance_scale=VALIDATION_IMAGE_GUIDANCE,
                        generator=gen,
                        output_type="np",
                    )
                img = np.asarray(out.images[0], dtype=np.float32)
                generated = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
                rows_out.append([main, *aux, target, generated])
                pe_gen.append(photometric_error(generated, target))
                pe_input.append(photometric_error(main, target))
        finally:
            pipe.unet.train()
        d = self.out / "validation"
        d.mkdir(parents=True, exist_ok=True)
        path = d / f"{checkpoint_name('unet', self.step)}.png"
        _write_atomic_bytes(path, encode_png(_grid(rows_out)))
        return {
            "phase": "validation",
            "step": self.step,
            "pe_generated": float(np.mean(pe_gen)),
            "pe_input": float(np.mean(pe_input)),
            "image": str(path.relative_to(self.out)),
            "time_s": round(self._elapsed(), 4),
        }

    # ------------------------------------------------------------ checkpoints

    def _state(self) -> dict[str, Any]:
        return {
            "version": STATE_VERSION,
            "step": self.step,
            "vae_step": self.vae_step,
            "vae_calibrated": self.vae_calibrated,
            "elapsed_s": self._elapsed(),
            "unet_opt": self.unet_opt.state_dict(),
            "unet_sched": self.unet_sched.state_dict(),
            "vae_opt": self.vae_opt.state_dict() if not self.vae_calibrated else None,
            "vae_sched": self.vae_sched.state_dict(),
            "scaler": self.scaler.state_dict(),
            "config": json.dumps(self.cfg.to_json()),
        }

    def _save_checkpoint(self) -> Path:
        phase = "unet" if self.vae_calibrated else "vae"
        step = self.step if phase == "unet" else self.vae_step
        root = self.out / CHECKPOINTS
        final = root / checkpoint_name(phase, step)
        if not self.shard.is_main or (final / STATE_FILE).is_file():
            return final
        tmp = root / f".partial-{final.name}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        _save(self.pipe, tmp / "model")
        torch.save(self._state(), tmp / STATE_FILE)
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        keep = self.cfg.keep_checkpoints
        for old in list_checkpoints(self.out)[: -keep if keep else None]:
            if old != final:
                shutil.rmtree(old, ignore_errors=True)
        return final

    def _check_resumable(self, ckpt: Path, saved: dict[str, Any]) -> None:
        now = self.cfg.to_json()
        fixed = list(_CURVE_FIELDS) + (["steps"] if self.cfg.lr_schedule == "cosine" else [])
        diffs = [
            f"{k}: checkpoint {saved.get(k)!r}, now {now.get(k)!r}"
            for k in fixed
            if saved.get(k) != now.get(k)
        ]
        if diffs:
            raise TrainError(
                f"cannot resume from {str(ckpt)!r}: the run that wrote it differs in "
                + "; ".join(diffs)
                + " (these shape the loss curve; use another --out to train anew)"
            )

    def _restore(self, ckpt: Path) -> None:
        state = torch.load(ckpt / STATE_FILE, map_location=self.device, weights_only=True)
        if state.get("version") != STATE_VERSION:
            raise TrainError(
                f"{str(ckpt / STATE_FILE)!r}: version {state.get('version')!r}, this code reads {STATE_VERSION}"
            )
        self._check_resumable(ckpt, json.loads(state["config"]))
        self.step, self.vae_step = int(state["step"]), int(state["vae_step"])
        self.vae_calibrated = bool(state["vae_calibrated"])
        self.elapsed_before = float(state["elapsed_s"])
        self.unet_opt.load_state_dict(state["unet_opt"])
        self.unet_sched.load_state_dict(state["unet_sched"])
        if state["vae_opt"] is not None:
            self.vae_opt.load_state_dict(state["vae_opt"])
        self.vae_sched.load_state_dict(state["vae_sched"])
        self.scaler.load_state_dict(state["scaler"])
        if self.vae_calibrated:
            self.pipe.vae.eval()
        # The loss log goes on from the checkpoint: later records (from a run that went on
        # past it and was lost) are dropped.
        order = {"vae": 0, "calibration": 1, "unet": 2, "validation": 2}
        here = (2, self.step) if self.vae_calibrated else (0, self.vae_step)
        kept = [
            r
            for r in read_loss_log(self.out)
            if (order.get(r.get("phase", ""), 2), int(r.get("step", 0))) <= here
        ]
        text = "".join(json.dumps(r) + "\n" for r in kept)
        if self.shard.is_main:
            _write_atomic_bytes(self.out / LOSS_JSONL, text.encode("utf-8"))

    # ------------------------------------------------------------ the run

    def run(self) -> TrainReport:
        cfg = self.cfg
        started = time.perf_counter()
        # 1. The output folder: resume, or refuse to mix a new run into an old one.
        self.out.mkdir(parents=True, exist_ok=True)
        ckpt = latest_checkpoint(self.out) if cfg.resume else None
        if not cfg.resume and (list_checkpoints(self.out) or (self.out / LOSS_JSONL).exists()):
            raise TrainError(
                f"{str(self.out)!r} holds a training run already (checkpoints or {LOSS_JSONL}); "
                "pass resume=True (--resume) to go on, or another out folder"
            )
        main = self.shard.is_main
        if cfg.resume and ckpt is None and main:
            log.info("no checkpoint in %s: starting afresh", self.out)
            (self.out / LOSS_JSONL).unlink(missing_ok=True)
        # Several processes: each has judged the folder before the main one writes to it.
        self.shard.wait()
        if self.device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True
        # 2. Data, model, optimisers (and their saved state).
        self._open_data()
        # Several processes share each batch: refuse one that does not divide, now.
        self.shard.rows(cfg.batch_size, "batch_size")
        self.shard.rows(self.vae_batch, "the VAE batch size")
        self._build_model(ckpt)
        self._make_optimizers()
        if ckpt is not None:
            self._restore(ckpt)
            if main:
                log.info(
                    "resuming from %s (vae step %d, unet step %d)", ckpt, self.vae_step, self.step
                )
        if main:
            (self.out / CONFIG_JSON).write_text(
                json.dumps(cfg.to_json(), indent=1) + "\n", encoding="utf-8"
            )
        stopped = "done"
        with _Progress(cfg.progress and main) as bar:
            # 3. VAE phase (models from scratch).
            if not self.vae_calibrated and self.vae_step < self.vae_steps:
                self.pipe.vae.requires_grad_(True)
                self.pipe.vae.train()
                bar.start("vae", self.vae_steps, self.vae_step)
                while self.vae_step < self.vae_steps:
                    rec = self._optimizer_step(
                        "vae",
                        self.vae_step,
                        1,
                        self._vae_micro,
                        self.vae_params,
                        self.vae_opt,
                        self.vae_sched,
                    )
                    self.vae_step += 1
                    self._check_loss(rec)
                    self._record(rec)
                    bar.advance(rec)
                    if cfg.checkpoint_every and self.vae_step % cfg.checkpoint_every == 0:
                        self._save_checkpoint()
                    if self._out_of_time(started):
                        stopped = "time budget"
                        break
                self.pipe.vae.requires_grad_(False)
            if stopped == "done" and not self.vae_calibrated:
                self._calibrate_vae()
            # 4. UNet phase.
            if stopped == "done":
                self.pipe.unet.requires_grad_(True)
                bar.start("unet", cfg.steps, self.step)
                while self.step < cfg.steps:
                    rec = self._optimizer_step(
                        "unet",
                        self.step,
                        cfg.grad_accum,
                        self._unet_micro,
                        self.unet_params,
                        self.unet_opt,
                        self.unet_sched,
                    )
                    self.step += 1
                    self._check_loss(rec)
                    self._record(rec)
                    bar.advance(rec)
                    validate = cfg.validate_every and self.step % cfg.validate_every == 0
                    if validate and self.val_rows and main:
                        self._record(self._validate())
                    if cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0:
                        self._save_checkpoint()
                    if self._out_of_time(started):
                        stopped = "time budget"
                        break
                validated = any(
                    r["phase"] == "validation" and r["step"] == self.step for r in self.history
                )
                if (
                    cfg.validate_every
                    and self.val_rows
                    and self.step > 0
                    and not validated
                    and main
                ):
                    self._record(self._validate())
        # 5. The last checkpoint (to resume or extend) and the final model.
        self._save_checkpoint()
        model_dir = self.out / "model"
        info = self.pipe.i2s_info
        extra = dict(info.extra)
        extra["training"] = {
            "data": str(Path(cfg.data).resolve()),
            # The dataset's n (frames per sequence) and identity: the n ablation
            # (evaluation/ablation.py) groups models by it.
            "frames_per_episode": self.ds.manifest.frames_per_episode,
            "data_fingerprint": self.ds.manifest.fingerprint,
            "steps": self.step,
            "vae_steps": self.vae_step,
            "image_size": cfg.image_size,
            "aux_views": list(self.aux_names),
            "processes": self.shard.world,
            "last_loss": next(
                (r["loss"] for r in reversed(read_loss_log(self.out)) if r.get("phase") == "unet"),
                None,
            ),
        }
        self.pipe.i2s_info = replace(info, extra=extra)
        if main:
            tmp = self.out / f".partial-model-{os.getpid()}"
            shutil.rmtree(tmp, ignore_errors=True)
            _save(self.pipe, tmp)
            shutil.rmtree(model_dir, ignore_errors=True)
            os.replace(tmp, model_dir)
        self.shard.wait()  # the model is there when any process returns
        return TrainReport(
            out=self.out,
            model_dir=model_dir,
            step=self.step,
            vae_step=self.vae_step,
            stopped=stopped,
            seconds=time.perf_counter() - started,
            history=self.history,
            resumed_from=ckpt,
            precision=self.precision,
            device=str(self.device),
            process=self.shard.rank,
            processes=self.shard.world,
        )


def train_foresight(config: TrainConfig) -> TrainReport:
    """Train (or fine-tune, or resume) an ``ip2p`` foresight model: see the module
    docstring. Returns a :class:`TrainReport`; the final model is ``report.model_dir``."""
    return _Trainer(config).run()
