"""The Foresight protocol: imagine the next subgoal image from the current view and a prompt.

This is step 1 of the paper's Algorithm 1: ``I_g ~ p(I_g | I_t, prompt[, aux views])``.
The loop then servos towards ``I_g`` and asks again from the new view; it stops when two
successive subgoals differ by less than ``eps_p`` (:func:`subgoal_difference`).

Backends, chosen by name from :data:`FORESIGHTS`: ``final-image`` (one fixed goal image,
the RTVS baseline), ``oracle`` (PRIVILEGED: views rendered by the simulator along an
expert path; simulation only), later ``ip2p`` (InstructPix2Pix) and ``remote``.

Imagining may be slow (100 diffusion steps take seconds) and may run on another machine,
so the loop must keep flying meanwhile. The contract:

1. ``imagine()`` never blocks the event loop: heavy work goes to a thread
   (``asyncio.to_thread``), a process or a remote server.
2. The caller runs it as a task of its ``TaskGroup`` and keeps servoing towards the
   previous subgoal (or holds) until the task is done, e.g.::

       task = tg.create_task(imagine_checked(foresight, Observation(frame), prompt, 30.0))
       ...                                 # servo ticks go on
       if task.done(): subgoal = task.result()

3. ``imagine()`` is cancellation-safe: a cancelled call leaves the backend usable.
4. Failures are typed: :class:`ForesightError`, :class:`ForesightTimeout`; a backend never
   returns a malformed image (:func:`imagine_checked` enforces it).
5. One ``imagine()`` per backend instance at a time; callers serialise.
6. ``privileged`` is True for backends that read simulator ground truth; the app refuses
   them on a real vehicle.

This module is core: it imports no Zenoh, simulator, MAVLink or torch.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from i2s_flight.registry import Registry
from i2s_flight.types import Frame, Pose


class ForesightError(RuntimeError):
    """A subgoal could not be imagined (the message names the backend and the cause)."""


class ForesightTimeout(ForesightError, TimeoutError):
    """A subgoal did not come within its deadline."""


@dataclass(frozen=True)
class Observation:
    """What a subgoal is imagined from: the current frame, and extra views for multi-view
    models. ``frame.pose_true`` is privileged (simulators only). ``camera_pose``: the
    camera's pose from the robot's OWN state, not a simulator's (an arm's kinematics,
    ``T_base_cam``; a drone's autopilot estimate, ``T_ned_cam``), for models that read it;
    None when unknown."""

    frame: Frame
    aux_frames: tuple[Frame, ...] = ()
    camera_pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.frame, Frame):
            raise TypeError(f"Observation.frame: expected a Frame, got {type(self.frame).__name__}")
        object.__setattr__(self, "aux_frames", tuple(self.aux_frames))

    @property
    def rgb(self) -> np.ndarray:
        return self.frame.rgb


#: ``Subgoal.info`` key: True when the subgoal was rendered from a level camera (it travels
#: with the info through the remote and service paths).
LEVEL_VIEW = "level_view"


@dataclass(frozen=True)
class Subgoal:
    """An imagined subgoal image.

    ``rgb``: HxWx3 uint8, the size of the observation; ``stamp_s``: the stamp of the
    observation it was imagined from (the camera's clock); ``source``: the backend name;
    ``info``: backend details for the log (steps, latency_s, waypoint, ...); backends that
    know the camera move the subgoal stands for put it there too (:func:`subgoal_motion`);
    ``pose_true``: privileged, where the view was rendered (oracle only).
    """

    rgb: np.ndarray
    stamp_s: float
    source: str
    info: dict[str, Any] = field(default_factory=dict)
    pose_true: Pose | None = None

    @property
    def level_view(self) -> bool:
        """The subgoal is a view from a level camera (``info["level_view"]``: a simulator
        render at a pose along a path), not an edit of the observation that keeps its tilt.
        A servo on a multirotor compares the current view with it at the matching tilt."""
        return bool(self.info.get(LEVEL_VIEW))

    def __post_init__(self) -> None:
        rgb = self.rgb
        if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
            shape = getattr(rgb, "shape", None)
            raise ValueError(f"Subgoal.rgb: expected an HxWx3 array, got shape {shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"Subgoal.rgb: expected dtype uint8, got {rgb.dtype}")
        if rgb.shape[0] == 0 or rgb.shape[1] == 0:
            raise ValueError(f"Subgoal.rgb: empty image of shape {rgb.shape}")
        if not np.isfinite(self.stamp_s):
            raise ValueError(f"Subgoal.stamp_s: must be finite, got {self.stamp_s}")


@runtime_checkable
class Foresight(Protocol):
    """Imagines subgoal images; see the module docstring for the rules."""

    name: str
    privileged: bool

    def reset(self) -> None:
        """Forget the episode (a new start pose, a new mission)."""
        ...

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal: ...

    async def close(self) -> None: ...


FORESIGHTS: Registry[Foresight] = Registry("foresight")


def subgoal_difference(a: Subgoal | np.ndarray, b: Subgoal | np.ndarray) -> float:
    """How much two successive subgoals differ, as the photometric error
    ``sum over pixels and channels of (a - b)^2 / (H * W)`` (compare with ``eps_p``)."""
    ra = a.rgb if isinstance(a, Subgoal) else np.asarray(a)
    rb = b.rgb if isinstance(b, Subgoal) else np.asarray(b)
    if ra.shape != rb.shape:
        raise ValueError(f"subgoal_difference: images differ in size, {ra.shape} and {rb.shape}")
    d = ra.astype(np.float64) - rb.astype(np.float64)
    return float(np.einsum("ijk,ijk->", d, d) / (ra.shape[0] * ra.shape[1]))


#: The ``Subgoal.info`` key of a backend that knows whether it has arrived (the warp
#: editors: True when the subgoal is the view itself, False while it asks for a move).
ARRIVED = "arrived"

#: The ``Subgoal.info`` keys of the camera move a subgoal stands for: ``t_m`` (right, down,
#: forward in the observation's camera frame, metres) and ``dyaw_deg`` (heading change,
#: positive turning right). The warp editor predicts them; the oracle knows them.
MOTION_KEYS = ("t_m", "dyaw_deg")


@dataclass(frozen=True)
class SubgoalMotion:
    """The camera move from the observation to where the foresight's step ends."""

    t_cam_m: np.ndarray  # (3,) right, down, forward in the observation's camera frame
    dyaw_rad: float  # positive: turning right


def subgoal_motion(subgoal: Subgoal) -> SubgoalMotion | None:
    """The move in ``subgoal.info`` (:data:`MOTION_KEYS`), or None where the backend gives
    none (InstructPix2Pix paints pixels and knows no motion) or it is not finite."""
    t, dyaw = (subgoal.info.get(key) for key in MOTION_KEYS)
    if t is None or dyaw is None:
        return None
    try:
        t_cam_m = np.asarray(t, dtype=np.float64).reshape(3)
        dyaw_rad = math.radians(float(dyaw))
    except (TypeError, ValueError):
        return None
    if not (np.all(np.isfinite(t_cam_m)) and math.isfinite(dyaw_rad)):
        return None
    return SubgoalMotion(t_cam_m, dyaw_rad)


def check_subgoal(name: str, subgoal: object, observation: Observation) -> Subgoal:
    """The contract on what ``imagine()`` returns: a :class:`Subgoal` the size of the
    observation. Raises :class:`ForesightError` naming what is wrong."""
    if not isinstance(subgoal, Subgoal):
        raise ForesightError(
            f"foresight {name!r}: imagine() returned {type(subgoal).__name__}, expected a Subgoal"
        )
    got, want = subgoal.rgb.shape, observation.rgb.shape
    if got != want:
        raise ForesightError(
            f"foresight {name!r}: subgoal is {got[1]}x{got[0]}, the observation "
            f"{want[1]}x{want[0]}; they must match"
        )
    return subgoal


async def imagine_checked(
    foresight: Foresight, observation: Observation, prompt: str, timeout_s: float
) -> Subgoal:
    """``foresight.imagine`` with a deadline and the contract checks.

    Raises :class:`ForesightTimeout` after ``timeout_s``, :class:`ForesightError` for a
    malformed subgoal or any other failure of the backend (the cause chained).
    """
    if not timeout_s > 0:
        raise ValueError(f"imagine_checked: timeout_s must be > 0, got {timeout_s}")
    name = getattr(foresight, "name", type(foresight).__name__)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    try:
        subgoal = await asyncio.wait_for(foresight.imagine(observation, prompt), timeout_s)
    except ForesightError:
        raise
    except asyncio.TimeoutError as e:
        if loop.time() - t0 >= timeout_s:
            raise ForesightTimeout(
                f"foresight {name!r}: no subgoal within {timeout_s} s for prompt {prompt!r}"
            ) from None
        raise ForesightTimeout(f"foresight {name!r}: {e}") from e
    except Exception as e:
        raise ForesightError(f"foresight {name!r}: {type(e).__name__}: {e}") from e
    return check_subgoal(name, subgoal, observation)


async def warm_up(foresight: Foresight) -> float:
    """Load what a backend would otherwise load on its first ``imagine()`` (its optional
    ``async load()``: ip2p's weights), so the first subgoal's deadline measures imagining,
    not reading weights, and a broken model fails on the ground. Returns the seconds spent."""
    load = getattr(foresight, "load", None)
    if load is None or not asyncio.iscoroutinefunction(load):
        return 0.0
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    try:
        await load()
    except ForesightError:
        raise
    except Exception as e:
        name = getattr(foresight, "name", type(foresight).__name__)
        raise ForesightError(f"foresight {name!r}: loading failed: {type(e).__name__}: {e}") from e
    return loop.time() - t0
