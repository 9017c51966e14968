"""Flow backends: registry, accuracy on a known shift, determinism, input checks, RAFT gating."""

from __future__ import annotations

import numpy as np
import pytest

from i2s_flight.flow import FLOW_ESTIMATORS, FlowEstimator, RAFTFlow, make_flow
from i2s_flight.types import FlowField
from tests.core._vision import textured


def _torchvision_available() -> bool:
    try:
        import torchvision  # noqa: F401
    except Exception:  # beside a mismatched torch it raises RuntimeError, not ImportError
        return False
    return True


BACKENDS = [("dis", {"preset": p}) for p in ("ultrafast", "fast", "medium")] + [("farneback", {})]


def test_backends_are_registered() -> None:
    assert {"dis", "farneback", "raft"} <= set(FLOW_ESTIMATORS.names())


@pytest.mark.parametrize(("name", "kw"), BACKENDS)
def test_recovers_a_known_shift(name: str, kw: dict[str, str]) -> None:
    a = textured()
    dx, dy = 3, -2
    b = np.roll(a, shift=(dy, dx), axis=(0, 1))  # b[y + dy, x + dx] = a[y, x]
    est = make_flow(name, **kw)
    assert isinstance(est, FlowEstimator)
    flow = est(a, b)
    assert isinstance(flow, FlowField)
    assert flow.uv_px.shape == (96, 128, 2)
    inner = flow.uv_px[16:-16, 16:-16].reshape(-1, 2)
    np.testing.assert_allclose(np.median(inner, axis=0), [dx, dy], atol=0.3)
    assert flow.method.startswith(name)


@pytest.mark.parametrize(("name", "kw"), BACKENDS)
def test_deterministic(name: str, kw: dict[str, str]) -> None:
    a, b = textured(seed=1), textured(seed=1)
    b = np.roll(b, 2, axis=1)
    est = make_flow(name, **kw)
    np.testing.assert_array_equal(est(a, b).uv_px, make_flow(name, **kw)(a, b).uv_px)


@pytest.mark.parametrize("name", ["dis", "farneback"])
@pytest.mark.parametrize(
    ("a", "b", "match"),
    [
        (np.zeros((32, 32), np.uint8), np.zeros((32, 32), np.uint8), "HxWx3"),
        (np.zeros((32, 32, 4), np.uint8), np.zeros((32, 32, 4), np.uint8), "HxWx3"),
        (np.zeros((32, 32, 3), np.float32), np.zeros((32, 32, 3), np.float32), "uint8"),
        (np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0, 3), np.uint8), "empty"),
        (np.zeros((32, 32, 3), np.uint8), np.zeros((32, 48, 3), np.uint8), "same size"),
        (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.uint8), "too small"),
        ([[1, 2, 3]], [[1, 2, 3]], "numpy array"),
    ],
)
def test_rejects_bad_input(name: str, a: object, b: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_flow(name)(a, b)  # type: ignore[arg-type]


def test_bad_options_name_the_value() -> None:
    with pytest.raises(ValueError, match="'turbo'"):
        make_flow("dis", preset="turbo")
    with pytest.raises(KeyError, match="known: dis, farneback, raft"):
        make_flow("flownet2")
    with pytest.raises(ValueError, match="poly_n"):
        make_flow("farneback", poly_n=4)


def test_raft_needs_a_local_weights_file(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        RAFTFlow(weights_path=tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="variant"):
        RAFTFlow(weights_path=tmp_path / "missing.pth", variant="huge")


@pytest.mark.skipif(_torchvision_available(), reason="torchvision is importable here")
def test_raft_without_torchvision_says_so(tmp_path) -> None:
    weights = tmp_path / "raft_small.pth"
    weights.write_bytes(b"not used")
    with pytest.raises(ImportError, match="torchvision"):
        make_flow("raft", weights_path=weights)


@pytest.mark.skipif(not _torchvision_available(), reason="torchvision is not importable")
def test_raft_runs_from_local_random_weights(tmp_path) -> None:
    import torch
    from torchvision.models.optical_flow import raft_small

    torch.manual_seed(0)
    weights = tmp_path / "raft_small.pth"
    torch.save(raft_small(weights=None).state_dict(), weights)
    est = make_flow("raft", weights_path=weights, variant="small", num_flow_updates=2)
    a = textured(60, 76)  # not a multiple of 8: padded inside
    flow = est(a, np.roll(a, 2, axis=1))
    assert flow.uv_px.shape == (60, 76, 2)
    assert np.all(np.isfinite(flow.uv_px))
