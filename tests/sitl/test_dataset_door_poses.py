"""The door-poses generator's sampling (real PyBullet, the ``door`` world)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as pb
import pytest

from sitl.dataset_door_poses import DoorPosesConfig, render_seed


@pytest.fixture()
def client() -> Iterator[int]:
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(physicsClientId=cid)


def test_a_sixth_of_the_views_lie_past_the_standoff_where_the_answer_is_to_back_off(
    client: int,
) -> None:
    cfg = DoorPosesConfig(seeds=1, samples=36, size=16)
    d = render_seed(3, cfg, client)
    wall_m, t_forward_m = d["targets"][:, 5], d["targets"][:, 2]
    close = d["targets"][2::6]  # sample k's part is k % 6; part 2 goes past the standoff
    # Past the standoff (nearer the wall than the expert's last view less the jitter)...
    assert np.min(close[:, 5]) < cfg.standoff_m - cfg.jitter_m
    # ...the expert path replanned from there backs off: its next step goes away from the wall.
    nearest = wall_m < cfg.standoff_m - cfg.jitter_m
    assert nearest.sum() >= 2 and np.all(t_forward_m[nearest] < 0)
    # Version 1 drew no view that near; the other parts stay as far as before.
    others = np.delete(np.arange(len(wall_m)), np.arange(2, len(wall_m), 6))
    assert np.min(wall_m[others]) > cfg.standoff_m - cfg.jitter_m - 0.1


def test_the_heading_spread_follows_jitter_deg(client: int) -> None:
    def spread(jitter_deg: float) -> float:
        cfg = DoorPosesConfig(seeds=1, samples=24, size=16, jitter_deg=jitter_deg, close_m=0.0)
        d = render_seed(5, cfg, client)
        return float(np.std(np.degrees(d["targets"][:, 3])))  # the turn back to the path

    narrow, wide = spread(4.0), spread(30.0)
    assert wide > 2.0 * narrow


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"jitter_deg": 100.0}, "--jitter-deg"), ({"close_m": 1.0}, "close_m"),
     ({"close_m": -0.1}, "close_m")],
)  # fmt: skip
def test_bad_sampling_settings_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DoorPosesConfig(**kwargs)
