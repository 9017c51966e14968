"""Tiny InstructPix2Pix models built from configs (no download): the tokenizer, the UNet's
channels per view, the multi-view pipeline's latents and guidance, conv_in widening, and
saving / loading."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

from diffusers import StableDiffusionInstructPix2PixPipeline  # noqa: E402

from i2s_flight.foresight.models import (  # noqa: E402
    MANIFEST,
    ModelFolderError,
    build_pipeline,
    build_tokenizer,
    load_model,
    resolve_dtype,
    save_model,
    unet_in_channels,
    widen_conv_in,
    write_tokenizer,
)
from i2s_flight.foresight.multiview import encode_condition_latents  # noqa: E402

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
PROMPT = "cross the door"


def _image(seed: int, size: int = 64) -> np.ndarray:
    """A smooth random float image in [0, 1] (the pipeline's numpy input)."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((4, 4, 3)).astype(np.float32)
    return np.kron(coarse, np.ones((size // 4, size // 4, 1), dtype=np.float32))


def _run(
    pipe: Any, image: np.ndarray, aux: list[np.ndarray] | None = None, **kw: Any
) -> np.ndarray:
    kw.setdefault("num_inference_steps", 3)
    out = pipe(
        PROMPT,
        image=image,
        generator=torch.Generator().manual_seed(kw.pop("seed", 0)),
        output_type="np",
        **({} if aux is None else {"aux_images": aux}),
        **kw,
    )
    return np.asarray(out.images)


def _n_params(pipe: Any) -> int:
    return sum(p.numel() for m in (pipe.unet, pipe.vae, pipe.text_encoder) for p in m.parameters())


def test_tokenizer_is_byte_level_written_by_code_and_loads(tmp_path: Path) -> None:
    d = write_tokenizer(tmp_path / "tok", max_prompt_tokens=77)
    assert (d / "merges.txt").read_text().startswith("#version")
    vocab = json.loads((d / "vocab.json").read_text())
    tok = build_tokenizer()
    assert len(tok) == len(vocab) and tok.model_max_length == 77
    ids = tok(PROMPT).input_ids
    assert ids[0] == tok.bos_token_id and ids[-1] == tok.eos_token_id
    assert len(ids) == 2 + 3  # one token per known word
    for text in ("Fly over the xylophone!", "café 3 m"):  # unknown words fall back to bytes
        enc = tok(text).input_ids
        assert max(enc) < len(tok)
        assert tok.decode(enc, skip_special_tokens=True).replace(" ", "") == text.lower().replace(
            " ", ""
        )
    padded = tok(PROMPT, padding="max_length", max_length=tok.model_max_length).input_ids
    assert len(padded) == 77


def test_unet_input_channels_follow_the_number_of_views() -> None:
    for n in (0, 1, 3):
        pipe = build_pipeline("tiny", n_aux_views=n)
        assert pipe.unet.config.in_channels == 8 + 4 * n == unet_in_channels(n)
        assert pipe.n_aux_views == n and pipe.i2s_info.n_aux_views == n
        assert pipe.text_encoder.config.vocab_size == len(pipe.tokenizer)
    tiny = build_pipeline("tiny")
    assert 1.5e6 < _n_params(tiny) < 2.5e6  # ~2 M
    assert tiny.vae_scale_factor == 8
    small = build_pipeline("small")
    assert _n_params(small) > 3 * _n_params(tiny) and small.vae_scale_factor == 4
    # Same seed, same weights; another seed, other weights; the global RNG is left alone.
    state = torch.random.get_rng_state()
    a, b = build_pipeline("tiny", seed=1), build_pipeline("tiny", seed=2)
    assert torch.equal(torch.random.get_rng_state(), state)
    w = tiny.unet.conv_in.weight
    assert torch.equal(w, build_pipeline("tiny").unet.conv_in.weight)
    assert not torch.equal(a.unet.conv_in.weight, b.unet.conv_in.weight)
    with pytest.raises(KeyError, match="known: tiny, small"):
        build_pipeline("huge")
    with pytest.raises(ValueError, match="multiple of the VAE"):
        build_pipeline("tiny", image_size=60)


def test_without_aux_views_it_is_diffusers_instruct_pix2pix() -> None:
    pipe = build_pipeline("tiny")
    ref: Any = StableDiffusionInstructPix2PixPipeline(
        **pipe.components, requires_safety_checker=False
    )
    ref.set_progress_bar_config(disable=True)
    img = _image(1)
    ours = _run(pipe, img, num_inference_steps=4)
    theirs = _run(ref, img, num_inference_steps=4)
    assert ours.shape == (1, 64, 64, 3)
    np.testing.assert_allclose(ours, theirs, atol=1e-6)
    # and the guidance scales matter (the comparison above is not trivially equal)
    assert np.abs(_run(pipe, img, num_inference_steps=4, guidance_scale=2.0) - ours).max() > 1e-3


def test_a_multi_view_model_generates_and_its_aux_views_condition_it() -> None:
    pipe = build_pipeline("tiny", n_aux_views=2)
    main, aux1, aux2 = _image(1), _image(2), _image(3)
    out = _run(pipe, main, [aux1, aux2])
    assert out.shape == (1, 64, 64, 3) and np.isfinite(out).all()
    np.testing.assert_array_equal(out, _run(pipe, main, [aux1, aux2]))  # seeded
    other = _run(pipe, main, [aux1, _image(4)])
    assert np.abs(other - out).max() > 1e-3  # the second aux view changes the subgoal
    with pytest.raises(ValueError, match=r"takes 2 auxiliary view\(s\).*got 1"):
        _run(pipe, main, [aux1])
    with pytest.raises(ValueError, match="aux view 2 has shape"):
        _run(pipe, main, [aux1, _image(3, size=32)])


def test_latents_are_ordered_per_view_and_guidance_is_three_way() -> None:
    pipe = build_pipeline("tiny", n_aux_views=2)
    views = [_image(1), _image(2), _image(3)]
    seen_in: list[Any] = []
    seen_out: list[Any] = []
    stepped: list[Any] = []
    pre = pipe.unet.register_forward_pre_hook(lambda m, args: seen_in.append(args[0].clone()))
    post = pipe.unet.register_forward_hook(lambda m, args, out: seen_out.append(out[0].clone()))
    step = pipe.scheduler.step

    def spy(model_output: Any, *args: Any, **kw: Any) -> Any:
        stepped.append(model_output.clone())
        return step(model_output, *args, **kw)

    pipe.scheduler.step = spy
    s_t, s_i = 3.0, 2.0
    try:
        _run(
            pipe,
            views[0],
            views[1:],
            num_inference_steps=2,
            guidance_scale=s_t,
            image_guidance_scale=s_i,
        )
    finally:
        pre.remove()
        post.remove()
    x = seen_in[0]
    assert x.shape == (3, 16, 8, 8)  # [text+views, views, neither] x [noisy, main, aux1, aux2]
    pixels = [pipe.image_processor.preprocess(v) for v in views]
    expected = torch.cat([pipe.vae.encode(p).latent_dist.mode() for p in pixels], dim=1)
    torch.testing.assert_close(x[0, 4:], expected[0], atol=1e-5, rtol=0)  # mode, not scaled
    torch.testing.assert_close(encode_condition_latents(pipe.vae, pixels), expected)
    torch.testing.assert_close(x[1, 4:], x[0, 4:])
    assert torch.count_nonzero(x[2, 4:]) == 0  # the unconditional branch drops ALL views
    torch.testing.assert_close(x[0, :4], x[2, :4])  # the same noisy latents in each branch
    eps_text, eps_img, eps_u = seen_out[0].chunk(3)
    expected_eps = eps_u + s_t * (eps_text - eps_img) + s_i * (eps_img - eps_u)
    torch.testing.assert_close(stepped[0], expected_eps)


def test_widening_conv_in_keeps_the_model_and_adds_silent_views() -> None:
    pipe = build_pipeline("tiny")
    img = _image(5)
    before = _run(pipe, img)
    old_w = pipe.unet.conv_in.weight.detach().clone()
    widen_conv_in(pipe.unet, unet_in_channels(1))
    w = pipe.unet.conv_in.weight
    assert w.shape[1] == 12 and pipe.unet.config.in_channels == 12 and pipe.n_aux_views == 1
    torch.testing.assert_close(w[:, :8], old_w, rtol=0, atol=0)
    assert torch.count_nonzero(w[:, 8:]) == 0
    # new weights are zero, so whatever the new view shows, the output is the old one
    np.testing.assert_allclose(_run(pipe, img, [_image(6)]), before, atol=1e-5)
    assert widen_conv_in(pipe.unet, 12) is pipe.unet  # no-op
    with pytest.raises(ValueError, match="cannot narrow it to 8"):
        widen_conv_in(pipe.unet, 8)


def test_a_saved_multi_view_model_loads_back_and_gives_the_same_output(tmp_path: Path) -> None:
    pipe = build_pipeline("tiny", n_aux_views=1, seed=4)
    main, aux = _image(7), _image(8)
    want = _run(pipe, main, [aux], seed=5)
    save_model(pipe, tmp_path / "m", prompt=PROMPT)
    manifest = json.loads((tmp_path / "m" / MANIFEST).read_text())
    assert (manifest["config"], manifest["n_aux_views"], manifest["image_size"]) == ("tiny", 1, 64)
    assert manifest["prompt"] == PROMPT and manifest["unet_in_channels"] == 12
    back = load_model(tmp_path / "m", device="cpu")
    assert back.n_aux_views == 1 and back.i2s_info.prompt == PROMPT
    assert back.unet.dtype == torch.float32
    assert np.abs(_run(back, main, [aux], seed=5) - want).max() < 1e-4
    # a manifest that disagrees with the weights is refused, naming both
    manifest["n_aux_views"] = 2
    (tmp_path / "m" / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelFolderError, match=r"n_aux_views=2 but the UNet has 12 input channels"):
        load_model(tmp_path / "m", device="cpu")


def test_dtype_and_device_choices() -> None:
    assert resolve_dtype("auto", "cpu") == torch.float32
    assert resolve_dtype("auto", "cuda:0") == torch.float16  # fp16 on CUDA
    assert resolve_dtype("bf16", "cpu") == torch.bfloat16
    with pytest.raises(ValueError, match="'float8'"):
        resolve_dtype("float8")
