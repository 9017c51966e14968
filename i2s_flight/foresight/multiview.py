"""Imagine2Servo-Multi-View: InstructPix2Pix conditioned on the main view and N auxiliary
views (e.g. an overhead camera).

Each view enters the denoiser as its VAE latent (the distribution's mode, NOT multiplied
by ``scaling_factor``; 4 channels), concatenated to the noisy latents along the channels::

    unet_input = cat([noisy (4), main (4), aux_1 (4), ..., aux_N (4)], dim=1)

so the UNet has ``8 + 4 N`` input channels and N = 0 is plain InstructPix2Pix (the
pipeline then gives what diffusers' ``StableDiffusionInstructPix2PixPipeline`` gives).
Training builds its condition with the same function, :func:`encode_condition_latents`,
and its "no image" dropout zeroes the whole condition (main and every auxiliary view).

Guidance, 3-way batch ``[text + views, views only, neither]``::

    eps = eps_u + s_T * (eps_text - eps_img) + s_I * (eps_img - eps_u)

where the unconditional branch has ALL view latents zeroed (and the empty prompt).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from diffusers import StableDiffusionInstructPix2PixPipeline
from diffusers.pipelines.stable_diffusion import StableDiffusionPipelineOutput


def n_aux_views_of(unet: Any, vae: Any) -> int:
    """How many auxiliary views a UNet takes: ``(in_channels - 2 * latent) / latent``."""
    lc = int(vae.config.latent_channels)
    c = int(unet.config.in_channels)
    extra = c - 2 * lc
    if extra < 0 or extra % lc:
        raise ValueError(
            f"UNet has {c} input channels; expected 2 * {lc} + {lc} * n_aux_views "
            "(noisy latents, main view, auxiliary views)"
        )
    return extra // lc


def encode_condition_latents(vae: Any, views: Sequence[torch.Tensor]) -> torch.Tensor:
    """The views' conditioning latents, concatenated in order ``[main, aux_1, ..., aux_N]``.

    ``views``: tensors ``(B, 3, H, W)`` in [-1, 1] (as ``VaeImageProcessor.preprocess``
    gives), all the same size. Each is encoded on its own with ``vae.encode(x).latent_dist
    .mode()`` (not scaled). Returns ``(B, 4 * len(views), H / f, W / f)``.
    """
    if not views:
        raise ValueError("encode_condition_latents: need at least the main view")
    shape = tuple(views[0].shape)
    for i, v in enumerate(views):
        if v.ndim != 4 or v.shape[1] != 3 or tuple(v.shape) != shape:
            name = "main view" if i == 0 else f"aux view {i}"
            raise ValueError(
                f"encode_condition_latents: {name} has shape {tuple(v.shape)}; every view "
                f"must be (B, 3, H, W) like the main view {shape}"
            )
    return torch.cat([vae.encode(v).latent_dist.mode() for v in views], dim=1)


# Any for the type checker: diffusers registers a pipeline's parts (unet, vae, ...) at run time.
_InstructPix2Pix: Any = StableDiffusionInstructPix2PixPipeline


class MultiViewInstructPix2PixPipeline(_InstructPix2Pix):
    """``StableDiffusionInstructPix2PixPipeline`` with ``aux_images``: the number of
    auxiliary views is read from the UNet (:attr:`n_aux_views`), and each call must pass
    exactly that many. Loading, saving, schedulers and offloading are diffusers'."""

    i2s_info: Any = None  # the model's ModelInfo (i2s_flight.foresight.models), if known

    @property
    def n_aux_views(self) -> int:
        return n_aux_views_of(self.unet, self.vae)

    @torch.no_grad()
    def __call__(
        self,
        prompt: str | list[str] | None = None,
        image: Any = None,
        aux_images: Sequence[Any] = (),
        num_inference_steps: int = 100,
        guidance_scale: float = 7.5,
        image_guidance_scale: float = 1.5,
        negative_prompt: str | list[str] | None = None,
        num_images_per_prompt: int = 1,
        eta: float = 0.0,
        generator: torch.Generator | list[torch.Generator] | None = None,
        latents: torch.Tensor | None = None,
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
        output_type: str = "pil",
        return_dict: bool = True,
        callback_on_step_end: Callable[[Any, int, Any, dict[str, Any]], dict[str, Any]]
        | None = None,
        callback_on_step_end_tensor_inputs: Sequence[str] = ("latents",),
        cross_attention_kwargs: dict[str, Any] | None = None,
    ) -> Any:
        """Imagine the edited main view.

        ``image``: the main view; ``aux_images``: the auxiliary views in the order the
        model was trained with (any input ``VaeImageProcessor.preprocess`` takes: PIL
        images, float arrays in [0, 1], tensors in [-1, 1]; all the size of ``image``).
        ``guidance_scale`` is s_T, ``image_guidance_scale`` s_I; guidance runs when
        s_T > 1 and s_I >= 1. ``callback_on_step_end(pipe, i, t, tensors)`` may raise to
        stop the loop (e.g. on cancellation). Other arguments as diffusers'.
        """
        # 0. Check inputs.
        if image is None:
            raise ValueError("`image` (the main view) cannot be None")
        aux = list(aux_images)
        n_aux = self.n_aux_views
        if len(aux) != n_aux:
            raise ValueError(
                f"this model takes {n_aux} auxiliary view(s) (UNet in_channels = "
                f"{self.unet.config.in_channels}), got {len(aux)}"
            )
        self.check_inputs(
            prompt,
            None,
            negative_prompt,
            prompt_embeds,
            negative_prompt_embeds,
            callback_on_step_end_tensor_inputs=list(callback_on_step_end_tensor_inputs),
        )
        self._guidance_scale = guidance_scale
        self._image_guidance_scale = image_guidance_scale
        cfg = self.do_classifier_free_guidance
        device = self._execution_device

        # 1. Batch size.
        if isinstance(prompt, str):
            batch_size = 1
        elif isinstance(prompt, list):
            batch_size = len(prompt)
        else:
            assert prompt_embeds is not None  # check_inputs: prompt or prompt_embeds
            batch_size = prompt_embeds.shape[0]
        n_images = batch_size * num_images_per_prompt

        # 2. Text: [prompt, negative, negative] with guidance.
        prompt_embeds = self._encode_prompt(
            prompt,
            device,
            num_images_per_prompt,
            cfg,
            negative_prompt,
            prompt_embeds=prompt_embeds,
            negative_prompt_embeds=negative_prompt_embeds,
        )
        dtype = prompt_embeds.dtype

        # 3. Views to tensors in [-1, 1].
        views = [
            self.image_processor.preprocess(v).to(device=device, dtype=dtype) for v in [image, *aux]
        ]

        # 4. Timesteps.
        self.scheduler.set_timesteps(num_inference_steps, device=device)
        timesteps = self.scheduler.timesteps

        # 5. View latents [main, aux_1..aux_N]; the unconditional branch zeroes all of them.
        image_latents = encode_condition_latents(self.vae, views)
        if image_latents.shape[0] == 1 and n_images > 1:
            image_latents = image_latents.repeat(n_images, 1, 1, 1)
        elif image_latents.shape[0] == batch_size and num_images_per_prompt > 1:
            image_latents = image_latents.repeat_interleave(num_images_per_prompt, dim=0)
        elif image_latents.shape[0] != n_images:
            raise ValueError(
                f"{image_latents.shape[0]} images for {batch_size} prompt(s) x "
                f"{num_images_per_prompt} image(s) per prompt"
            )
        if cfg:
            image_latents = torch.cat(
                [image_latents, image_latents, torch.zeros_like(image_latents)], dim=0
            )

        # 6. Initial noise.
        num_channels_latents = self.vae.config.latent_channels
        height = image_latents.shape[-2] * self.vae_scale_factor
        width = image_latents.shape[-1] * self.vae_scale_factor
        latents = self.prepare_latents(
            n_images, num_channels_latents, height, width, dtype, device, generator, latents
        )

        # 7. The UNet must take noisy + view latents.
        total = num_channels_latents + image_latents.shape[1]
        if total != self.unet.config.in_channels:
            raise ValueError(
                f"UNet takes {self.unet.config.in_channels} input channels, but noisy "
                f"latents ({num_channels_latents}) + {1 + n_aux} view(s) give {total}"
            )
        extra_step_kwargs = self.prepare_extra_step_kwargs(generator, eta)

        # 8. Denoising loop with 3-way guidance.
        self._num_timesteps = len(timesteps)
        for i, t in enumerate(timesteps):
            model_input = torch.cat([latents] * 3) if cfg else latents
            model_input = self.scheduler.scale_model_input(model_input, t)
            model_input = torch.cat([model_input, image_latents], dim=1)
            noise_pred = self.unet(
                model_input,
                t,
                encoder_hidden_states=prompt_embeds,
                cross_attention_kwargs=cross_attention_kwargs,
                return_dict=False,
            )[0]
            if cfg:
                eps_text, eps_img, eps_u = noise_pred.chunk(3)
                noise_pred = (
                    eps_u
                    + self.guidance_scale * (eps_text - eps_img)
                    + self.image_guidance_scale * (eps_img - eps_u)
                )
            latents = self.scheduler.step(
                noise_pred, t, latents, **extra_step_kwargs, return_dict=False
            )[0]
            if callback_on_step_end is not None:
                tensors = {"latents": latents, "prompt_embeds": prompt_embeds}
                tensors["image_latents"] = image_latents
                out = callback_on_step_end(
                    self, i, t, {k: tensors[k] for k in callback_on_step_end_tensor_inputs}
                )
                latents = out.pop("latents", latents)
                prompt_embeds = out.pop("prompt_embeds", prompt_embeds)
                image_latents = out.pop("image_latents", image_latents)

        # 9. Decode.
        result: Any = latents
        if output_type != "latent":
            scaled = latents / self.vae.config.scaling_factor
            decoded = self.vae.decode(scaled, return_dict=False)[0]
            result = self.image_processor.postprocess(decoded, output_type=output_type)
        self.maybe_free_model_hooks()
        if not return_dict:
            return (result, None)
        return StableDiffusionPipelineOutput(images=result, nsfw_content_detected=None)
