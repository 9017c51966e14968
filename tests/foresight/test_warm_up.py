"""warm_up: lazy backends load before flight; a model that cannot load fails on the ground."""

from __future__ import annotations

from pathlib import Path

import pytest

from i2s_flight.foresight.base import ForesightError, warm_up
from i2s_flight.foresight.final_image import FinalImageForesight


async def test_a_backend_without_load_needs_no_warm_up() -> None:
    import numpy as np

    fs = FinalImageForesight(np.zeros((8, 8, 3), np.uint8))
    assert await warm_up(fs) == 0.0


async def test_ip2p_loads_its_weights_in_warm_up_and_a_broken_folder_fails_there(
    tmp_path: Path,
) -> None:
    pytest.importorskip("diffusers")
    from i2s_flight.foresight.ip2p import IP2PForesight
    from i2s_flight.foresight.models import build_pipeline, save_model

    good = save_model(build_pipeline("tiny", seed=0, image_size=32), tmp_path / "tiny")
    fs = IP2PForesight(good, steps=1, freeze_gc=False)
    try:
        assert await warm_up(fs) > 0.0
        assert fs.pipeline is not None  # loaded: the first imagine() only generates
    finally:
        await fs.close()
    (good / "unet" / "diffusion_pytorch_model.safetensors").write_bytes(b"broken")
    broken = IP2PForesight(good, steps=1, freeze_gc=False)
    try:
        with pytest.raises(ForesightError, match="ip2p"):
            await warm_up(broken)
    finally:
        await broken.close()
