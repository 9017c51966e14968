"""The trainer's state and one optimiser step: the data, the model, the optimisers, the
losses (UNet epsilon MSE, VAE reconstruction), the seeded micro-batches, the loss log.
Checkpoints, validation and the run itself are in :mod:`i2s_flight.foresight.train`."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from i2s_flight.datasets.format import ForesightDataset, SampleRow, read_png
from i2s_flight.foresight.ip2p import resize_rgb
from i2s_flight.foresight.models import (
    load_model,
    make_scheduler,
    resolve_device,
    unet_in_channels,
    widen_conv_in,
)
from i2s_flight.foresight.train_config import (
    ENCODE_CHUNK,
    LOSS_JSONL,
    PHASES,
    TrainConfig,
    TrainError,
)
from i2s_flight.foresight.train_dist import open_shard, shard_device
from i2s_flight.foresight.train_io import (
    _no_library_progress_bars,
    _seed_for,
    _to_tensor,
    resolve_mixed_precision,
)

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- trainer


class _TrainerSteps:
    """State, model, optimisers, losses, one optimiser step, bookkeeping."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.out = Path(cfg.out)
        # Under `accelerate launch` with several processes: this one's slice of every batch
        # (i2s_flight.foresight.train_dist).
        self.shard = open_shard(cfg.device)
        self.device = torch.device(shard_device(self.shard, cfg.device, resolve_device(cfg.device)))
        self.precision = resolve_mixed_precision(cfg.mixed_precision, str(self.device))
        self.amp_dtype = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(self.precision)
        self.vae_steps = cfg.resolved_vae_steps
        self.vae_batch = cfg.vae_batch_size or cfg.batch_size
        self.history: list[dict[str, Any]] = []
        self.t0 = time.perf_counter()
        self.elapsed_before = 0.0  # wall time of the runs this one resumes
        self.step = 0
        self.vae_step = 0
        self.vae_calibrated = False
        self.latents: dict[str, torch.Tensor] = {}
        self._perms: dict[tuple[str, int], np.ndarray] = {}
        self._bad_losses = 0

    # ------------------------------------------------------------ setup

    def _open_data(self) -> None:
        cfg = self.cfg
        self.ds = ForesightDataset(cfg.data, aux_views=cfg.aux_views)
        self.rows: list[SampleRow] = list(self.ds.rows)
        if not self.rows:
            raise TrainError(f"dataset {str(cfg.data)!r} has no (input, target) pairs")
        self.aux_names = self.ds.aux_views
        prompts = sorted({r.prompt for r in self.rows})
        self.prompt = prompts[0] if len(prompts) == 1 else ""
        # Every image the autoencoder learns from: all views, inputs and targets.
        paths: dict[str, None] = {}
        for r in self.rows:
            for p in (r.input_path, r.target_path, *r.aux_input_paths.values()):
                paths[str(p)] = None
            for v in self.aux_names:
                paths[str(r.aux_target_paths[v])] = None
        self.image_paths = list(paths)
        self.image_index = {p: i for i, p in enumerate(self.image_paths)}
        k = min(self.cfg.validation_samples, len(self.rows))
        self.val_rows = (
            [
                self.rows[i]
                for i in sorted({round(x) for x in np.linspace(0, len(self.rows) - 1, k)})
            ]
            if k
            else []
        )

    def _build_model(self, resume_dir: Path | None) -> None:
        cfg = self.cfg
        n_aux = len(self.aux_names)
        if resume_dir is not None:
            self.pipe = self._load_model(resume_dir / "model")
        elif cfg.init is not None:
            self.pipe = self._load_model(Path(cfg.init))
            n_model = self.pipe.n_aux_views
            if n_aux < n_model:
                raise TrainError(
                    f"model {str(cfg.init)!r} takes {n_model} auxiliary view(s), the dataset "
                    f"gives {n_aux} ({list(self.aux_names)}); pass a dataset with them"
                )
            if n_aux > n_model:
                log.info("widening conv_in: %d -> %d aux views (new channels zero)", n_model, n_aux)
                widen_conv_in(self.pipe.unet, unet_in_channels(n_aux))
        else:
            from i2s_flight.foresight.models import build_pipeline

            self.pipe = build_pipeline(
                cfg.config,
                n_aux_views=n_aux,
                seed=cfg.seed,
                image_size=cfg.image_size,
                prompt=self.prompt,
            ).to(self.device)
        pipe = self.pipe
        factor = 2 ** (len(pipe.vae.config.block_out_channels) - 1)
        if cfg.image_size % factor:
            raise TrainError(
                f"TrainConfig.image_size: {cfg.image_size} is not a multiple of the VAE's "
                f"downsampling factor {factor}"
            )
        pipe.unet.register_to_config(sample_size=cfg.image_size // factor)
        pipe.i2s_info = replace(pipe.i2s_info, image_size=cfg.image_size, prompt=self.prompt)
        self.noise_scheduler = make_scheduler("ddpm", pipe.scheduler.config)
        for module in (pipe.text_encoder, pipe.vae, pipe.unet):
            module.requires_grad_(False)
        pipe.text_encoder.eval()
        pipe.unet.train()
        with torch.no_grad():
            self.empty_embeds = self._encode_prompt("")
            self.prompt_embeds = {p: self._encode_prompt(p) for p in {r.prompt for r in self.rows}}

    def _load_model(self, folder: Path) -> Any:
        with _no_library_progress_bars():
            return load_model(folder, device=str(self.device), dtype=torch.float32)

    def _encode_prompt(self, prompt: str) -> torch.Tensor:
        # The pipeline's own text encoding, so training and inference embed prompts alike.
        embeds: torch.Tensor = self.pipe._encode_prompt(prompt, self.device, 1, False)
        return embeds[0].float()

    def _make_optimizers(self) -> None:
        from diffusers.optimization import get_scheduler

        cfg = self.cfg
        pipe = self.pipe
        # One kernel per step on CUDA; multi-tensor on the CPU (the per-tensor loop costs
        # half as much again as a tiny model's backward pass).
        fused = self.device.type == "cuda"
        opt_kw: dict[str, Any] = {"fused": True} if fused else {"foreach": True}
        self.unet_params = list(pipe.unet.parameters())
        self.unet_opt = torch.optim.AdamW(
            self.unet_params,
            lr=cfg.lr,
            betas=cfg.adam_betas,
            eps=cfg.adam_eps,
            weight_decay=cfg.weight_decay,
            **opt_kw,
        )
        name = "constant_with_warmup" if cfg.lr_schedule == "constant" else "cosine"
        self.unet_sched = get_scheduler(
            name,
            self.unet_opt,
            num_warmup_steps=cfg.warmup_steps,
            num_training_steps=max(cfg.steps, 1),
        )
        self.vae_params = list(pipe.vae.parameters())
        self.vae_opt = torch.optim.AdamW(
            self.vae_params,
            lr=cfg.vae_lr,
            betas=cfg.adam_betas,
            eps=cfg.adam_eps,
            weight_decay=cfg.weight_decay,
            **opt_kw,
        )
        vae_warmup = min(cfg.warmup_steps, self.vae_steps // 10)
        self.vae_sched = get_scheduler(
            "constant_with_warmup", self.vae_opt, num_warmup_steps=vae_warmup
        )
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.precision == "fp16")

    # ------------------------------------------------------------ data

    def _load(self, path: str | Path) -> np.ndarray:
        size = self.cfg.image_size
        return resize_rgb(read_png(path), size, size)

    def _indices(self, phase: str, micro: int, n: int, batch: int) -> list[int]:
        """Items ``micro * batch ..`` of an endless stream of per-epoch permutations of
        ``range(n)``, each seeded by ``(seed, phase, epoch)``: a pure function of the step."""
        out = []
        for pos in range(micro * batch, (micro + 1) * batch):
            epoch, k = divmod(pos, n)
            key = (phase, epoch)
            perm = self._perms.get(key)
            if perm is None:
                rng = np.random.default_rng([self.cfg.seed, PHASES.index(phase), epoch])
                perm = rng.permutation(n)
                self._perms = {key: perm}  # one epoch at a time is all a step needs
            out.append(int(perm[k]))
        return out

    def _generator(self, phase: str, micro: int) -> torch.Generator:
        return torch.Generator(device=self.device).manual_seed(
            _seed_for(self.cfg.seed, phase, micro)
        )

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if self.amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type="cuda", dtype=self.amp_dtype)

    def _latent_params(self, paths: Sequence[str | Path]) -> torch.Tensor:
        """(B, 2 * latent, h, w): each image's latent distribution (mean, log variance) as
        the frozen VAE's encoder gives it. With ``cache_latents`` each image is encoded
        once, in fixed chunks of :data:`ENCODE_CHUNK` images in dataset order, so its
        numbers never depend on which step first asked for it (a resumed run gets the very
        same ones)."""
        keys = [str(p) for p in paths]
        if not self.cfg.cache_latents:
            return self._encode(keys)
        missing = dict.fromkeys(k for k in keys if k not in self.latents)
        for chunk in dict.fromkeys(self.image_index[k] // ENCODE_CHUNK for k in missing):
            names = self.image_paths[chunk * ENCODE_CHUNK : (chunk + 1) * ENCODE_CHUNK]
            self.latents.update(zip(names, self._encode(names), strict=True))
        return torch.stack([self.latents[k] for k in keys])

    def _encode(self, paths: Sequence[str]) -> torch.Tensor:
        with torch.no_grad(), self._autocast():
            x = _to_tensor([self._load(p) for p in paths], self.device)
            moments: torch.Tensor = self.pipe.vae.encode(x).latent_dist.parameters
        return moments.float()

    # ------------------------------------------------------------ losses

    def _unet_loss(self, rows: Sequence[SampleRow], gen: torch.Generator) -> torch.Tensor:
        from diffusers.models.autoencoders.vae import DiagonalGaussianDistribution

        pipe, q = self.pipe, self.cfg.conditioning_dropout
        # Every draw is made at the whole batch's shape and this process keeps its slice
        # (all of it with one process), so N processes see what one would.
        b = len(rows)
        mine = self.shard.rows(b, "batch_size")
        rows = rows[mine]
        bm = len(rows)
        # 1. Target latents: a VAE sample of the target frame, scaled.
        target = DiagonalGaussianDistribution(self._latent_params([r.target_path for r in rows]))
        eps = self._draw(torch.randn, (b, *target.mean.shape[1:]), gen)[mine]
        latents = (target.mean + target.std * eps) * pipe.vae.config.scaling_factor
        # 2. Condition: [main, aux_1..aux_N] latents, the mode, unscaled.
        views = [
            [r.input_path for r in rows],
            *([r.aux_input_paths[v] for r in rows] for v in self.aux_names),
        ]
        cond = torch.cat(
            [DiagonalGaussianDistribution(self._latent_params(v)).mode() for v in views], dim=1
        )
        # 3. Noise at t ~ U{0..T-1}.
        noise = self._draw(torch.randn, (b, *latents.shape[1:]), gen)[mine]
        n_t = int(self.noise_scheduler.config.num_train_timesteps)
        t = torch.randint(0, n_t, (b,), generator=gen, device=self.device)[mine]
        noisy = self.noise_scheduler.add_noise(latents, noise, t)
        # 4. Conditioning dropout: r < 2q drops the prompt, q <= r < 3q the image condition.
        r = torch.rand(b, generator=gen, device=self.device)[mine]
        embeds = torch.stack([self.prompt_embeds[row.prompt] for row in rows])
        drop_text = (r < 2 * q).view(bm, 1, 1)
        embeds = torch.where(drop_text, self.empty_embeds.unsqueeze(0), embeds)
        keep_image = 1.0 - ((r >= q) & (r < 3 * q)).float()
        cond = cond * keep_image.view(bm, 1, 1, 1)
        # 5. Predict the noise (or velocity).
        with self._autocast():
            pred = pipe.unet(
                torch.cat([noisy, cond], dim=1), t, encoder_hidden_states=embeds, return_dict=False
            )[0]
        kind = self.noise_scheduler.config.prediction_type
        if kind == "epsilon":
            goal = noise
        elif kind == "v_prediction":
            goal = self.noise_scheduler.get_velocity(latents, noise, t)
        else:
            raise TrainError(
                f"scheduler prediction_type {kind!r}: expected 'epsilon' or 'v_prediction'"
            )
        return F.mse_loss(pred.float(), goal.float())

    def _vae_loss(self, paths: Sequence[str], gen: torch.Generator) -> torch.Tensor:
        b = len(paths)
        mine = self.shard.rows(b, "the VAE batch size")
        x = _to_tensor([self._load(p) for p in paths[mine]], self.device)
        from diffusers.models.autoencoders.vae import DiagonalGaussianDistribution

        vae = self.pipe.vae
        with self._autocast():
            moments = vae.encode(x).latent_dist.parameters
        # The KL sums over every latent element: in float32 (float16 overflows at 256 px).
        posterior = DiagonalGaussianDistribution(moments.float())
        # The sample's noise drawn for the whole batch, this process's slice kept.
        eps = self._draw(torch.randn, (b, *posterior.mean.shape[1:]), gen)[mine]
        with self._autocast():
            recon = vae.decode(posterior.mean + posterior.std * eps, return_dict=False)[0]
        rec = F.l1_loss(recon.float(), x)
        kl = posterior.kl().mean() / float(x[0].numel())
        return rec + self.cfg.kl_weight * kl

    def _draw(self, fn: Any, shape: tuple[int, ...], gen: torch.Generator) -> torch.Tensor:
        # As diffusers' randn_tensor draws with one generator: float32 on this device.
        out: torch.Tensor = fn(shape, generator=gen, device=self.device, dtype=torch.float32)
        return out

    # ------------------------------------------------------------ steps

    def _optimizer_step(
        self,
        phase: str,
        step: int,
        accum: int,
        micro_loss: Callable[[int, torch.Generator], torch.Tensor],
        params: list[torch.nn.Parameter],
        opt: torch.optim.Optimizer,
        sched: Any,
    ) -> dict[str, Any]:
        opt.zero_grad(set_to_none=True)
        total = torch.zeros((), device=self.device)
        for micro in range(accum):
            m = step * accum + micro
            loss = micro_loss(m, self._generator(phase, m))
            self.scaler.scale(loss / accum).backward()
            total += loss.detach()
        # Several processes: one mean of the (still scaled) gradients, so every process
        # unscales, clips and steps the same numbers.
        self.shard.average_gradients(params)
        total = self.shard.mean(total)
        self.scaler.unscale_(opt)
        grad_norm = (
            torch.nn.utils.clip_grad_norm_(params, self.cfg.max_grad_norm)
            if self.cfg.max_grad_norm > 0
            else torch.tensor(math.nan)
        )
        lr = float(sched.get_last_lr()[0])
        self.scaler.step(opt)
        self.scaler.update()
        sched.step()
        return {
            "phase": phase,
            "step": step + 1,
            "loss": float(total) / accum,
            "lr": lr,
            "grad_norm": float(grad_norm),
            "time_s": round(self._elapsed(), 4),
        }

    def _unet_micro(self, m: int, gen: torch.Generator) -> torch.Tensor:
        idx = self._indices("unet", m, len(self.rows), self.cfg.batch_size)
        return self._unet_loss([self.rows[i] for i in idx], gen)

    def _vae_micro(self, m: int, gen: torch.Generator) -> torch.Tensor:
        idx = self._indices("vae", m, len(self.image_paths), self.vae_batch)
        return self._vae_loss([self.image_paths[i] for i in idx], gen)

    # ------------------------------------------------------------ bookkeeping

    def _elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    def _record(self, rec: dict[str, Any]) -> None:
        self.history.append(rec)
        if not self.shard.is_main:
            return
        with open(self.out / LOSS_JSONL, "a", encoding="utf-8") as f:
            f.write(json.dumps(rec) + "\n")

    def _check_loss(self, rec: dict[str, Any]) -> None:
        """Raise after 10 non-finite losses in a row (one now and then is fp16 overflow,
        which the grad scaler skips)."""
        self._bad_losses = 0 if math.isfinite(rec["loss"]) else self._bad_losses + 1
        if self._bad_losses >= 10:
            raise TrainError(
                f"loss is {rec['loss']} for {self._bad_losses} steps in a row at "
                f"{rec['phase']} step {rec['step']}; lower the learning rate (lr "
                f"{self.cfg.lr}, vae_lr {self.cfg.vae_lr})"
            )

    def _out_of_time(self, started: float) -> bool:
        m = self.cfg.max_minutes
        # Decided together: a process that stopped alone would leave the others waiting.
        return self.shard.any(m is not None and time.perf_counter() - started >= 60.0 * m)
