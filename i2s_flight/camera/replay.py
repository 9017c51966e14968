"""``replay``: a recorded folder of images, or a video file, played back as a camera.

A recording folder (what :func:`write_recording` writes)::

    000000.png, 000001.png, ...   frames, in name order (.png, .jpg or .jpeg)
    intrinsics.json               optional: {"fx", "fy", "cx", "cy", "width", "height"}
                                  or {"vfov_deg": 60}; else give intrinsics/vfov_deg
    stamps.txt                    optional: one stamp_s per line, one per frame
    poses.jsonl                   optional: one camera pose per line (privileged, sim
                                  recordings): {"p_m": [..], "q_wxyz": [..], "parent", "child"}

Pacing: ``rate_hz`` if given; else the recorded stamps' spacing; else 30 Hz. With
``realtime=False`` the next frame comes as soon as the previous one has been taken, so
nothing is dropped (offline evaluation, deterministic tests). Stamps are the recorded
ones, else ``index / rate``. ``loop`` repeats the recording with stamps that keep rising.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from i2s_flight.camera.base import CameraError, ThreadedCamera
from i2s_flight.camera.opencv import FrameShaper
from i2s_flight.types import Frame, Intrinsics, Pose

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEFAULT_RATE_HZ = 30.0


def write_recording(folder: str | Path, frames: Iterable[Frame]) -> Path:
    """Write frames as a recording folder (PNGs, intrinsics.json, stamps.txt and, when
    the frames carry one, poses.jsonl). All frames must share one K."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    stamps: list[str] = []
    poses: list[str] = []
    K: Intrinsics | None = None
    for k, frame in enumerate(frames):
        if K is None:
            K = frame.intrinsics
        elif frame.intrinsics != K:
            raise ValueError(
                f"write_recording: frame {k} has intrinsics {frame.intrinsics}, the first "
                f"had {K}; a recording has one K"
            )
        path = out / f"{k:06d}.png"
        if not cv2.imwrite(str(path), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)):
            raise OSError(f"write_recording: could not write {path}")
        stamps.append(repr(float(frame.stamp_s)))
        if frame.pose_true is not None:
            p = frame.pose_true
            poses.append(
                json.dumps(
                    {
                        "p_m": p.p_m.tolist(),
                        "q_wxyz": p.q_wxyz.tolist(),
                        "parent": p.parent,
                        "child": p.child,
                    }
                )
            )
    if K is None:
        raise ValueError("write_recording: no frames")
    (out / "intrinsics.json").write_text(
        json.dumps(
            {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width, "height": K.height}
        )
    )
    (out / "stamps.txt").write_text("\n".join(stamps) + "\n")
    if poses:
        if len(poses) != len(stamps):
            raise ValueError("write_recording: some frames carry pose_true and some do not")
        (out / "poses.jsonl").write_text("\n".join(poses) + "\n")
    return out


def _load_intrinsics(path: Path) -> tuple[Intrinsics | None, float | None]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise CameraError(f"replay: cannot read {path}: {e}") from None
    if not isinstance(data, dict):
        raise CameraError(f"replay: {path} must hold a JSON object, got {type(data).__name__}")
    if set(data) == {"vfov_deg"}:
        return None, float(data["vfov_deg"])
    need = ("fx", "fy", "cx", "cy", "width", "height")
    missing = [k for k in need if k not in data]
    if missing:
        raise CameraError(
            f"replay: {path} lacks {', '.join(missing)}; expected {{{', '.join(need)}}} "
            'or {"vfov_deg": ...}'
        )
    try:
        K = Intrinsics(
            fx=float(data["fx"]),
            fy=float(data["fy"]),
            cx=float(data["cx"]),
            cy=float(data["cy"]),
            width=int(data["width"]),
            height=int(data["height"]),
        )
    except (TypeError, ValueError) as e:
        raise CameraError(f"replay: {path}: {e}") from None
    return K, None


def _load_stamps(path: Path, n: int) -> list[float]:
    lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) != n:
        raise CameraError(f"replay: {path} has {len(lines)} stamps for {n} images")
    try:
        stamps = [float(ln) for ln in lines]
    except ValueError as e:
        raise CameraError(f"replay: {path}: {e}") from None
    if not all(np.isfinite(stamps)) or bool(np.any(np.diff(stamps) <= 0)):
        raise CameraError(f"replay: {path}: stamps must be finite and strictly increasing")
    return stamps


def _load_poses(path: Path, n: int) -> list[Pose]:
    poses: list[Pose] = []
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) != n:
        raise CameraError(f"replay: {path} has {len(lines)} poses for {n} images")
    for k, ln in enumerate(lines):
        try:
            d = json.loads(ln)
            poses.append(
                Pose(
                    p_m=np.asarray(d["p_m"], dtype=np.float64),
                    q_wxyz=np.asarray(d["q_wxyz"], dtype=np.float64),
                    parent=str(d.get("parent", "ned")),
                    child=str(d.get("child", "camera")),
                )
            )
        except (KeyError, TypeError, ValueError) as e:
            raise CameraError(f"replay: {path} line {k + 1}: {e}") from None
    return poses


class ReplayCamera(ThreadedCamera):
    """Plays a recording folder or a video file (see the module docstring)."""

    name = "replay"

    def __init__(
        self,
        path: str | Path,
        *,
        rate_hz: float | None = None,
        realtime: bool = True,
        loop: bool = False,
        intrinsics: Intrinsics | None = None,
        vfov_deg: float | None = None,
        width: int | None = None,
        height: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(clock=clock)
        self.path = Path(path)
        self.name = f"replay:{self.path.name}"
        if rate_hz is not None and not rate_hz > 0:
            raise CameraError(f"camera {self.name!r}: rate_hz must be > 0, got {rate_hz}")
        self._rate_hz = rate_hz
        self._realtime = realtime
        self._loop_play = loop
        self._K_arg, self._vfov_arg, self._size = intrinsics, vfov_deg, (width, height)
        self._images: list[Path] = []
        self._stamps: list[float] | None = None
        self._poses: Sequence[Pose | None] = ()
        self._video: Any = None
        self._shaper: FrameShaper | None = None
        self._taken = threading.Event()
        self._pushed = 0  # frames the reader has sent to the event loop

    # --- opening ------------------------------------------------------------------------
    def _prepare(self) -> None:
        K, vfov = self._K_arg, self._vfov_arg
        if self.path.is_dir():
            self._images = sorted(
                p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
            )
            if not self._images:
                raise CameraError(
                    f"camera {self.name!r}: no {'/'.join(IMAGE_SUFFIXES)} images in {self.path}"
                )
            n = len(self._images)
            if K is None and vfov is None and (self.path / "intrinsics.json").is_file():
                K, vfov = _load_intrinsics(self.path / "intrinsics.json")
            if (self.path / "stamps.txt").is_file():
                self._stamps = _load_stamps(self.path / "stamps.txt", n)
            self._poses = (
                _load_poses(self.path / "poses.jsonl", n)
                if (self.path / "poses.jsonl").is_file()
                else [None] * n
            )
        elif self.path.is_file():
            self._video = cv2.VideoCapture(str(self.path))
            if not self._video.isOpened():
                self._video.release()
                raise CameraError(f"camera {self.name!r}: OpenCV cannot read {self.path}")
        else:
            raise CameraError(f"camera {self.name!r}: no such folder or video file {self.path}")
        w, h = self._size
        self._shaper = FrameShaper(f"camera {self.name!r}", K, vfov, w, h)

    def _release(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None

    def _take(self, seq: int) -> None:
        super()._take(seq)
        if seq >= self._pushed:  # the newest frame the reader sent has been taken
            self._taken.set()

    # --- playing (worker thread) ----------------------------------------------------------
    def _nominal_period_s(self) -> float:
        if self._rate_hz is not None:
            return 1.0 / self._rate_hz
        st = self._stamps
        if st is not None and len(st) > 1:
            return (st[-1] - st[0]) / (len(st) - 1)
        if self._video is not None:
            fps = float(self._video.get(cv2.CAP_PROP_FPS) or 0.0)
            if fps > 0:
                return 1.0 / fps
        return 1.0 / DEFAULT_RATE_HZ

    def _period_s(self, k: int) -> float:
        """How long to show recording frame ``k``."""
        st = self._stamps
        if self._rate_hz is None and st is not None and k + 1 < len(st):
            return st[k + 1] - st[k]
        return self._nominal_period_s()

    def _stamp(self, k: int) -> float:
        """Recording frame ``k``'s stamp: the recorded one, else ``k`` nominal periods."""
        if self._stamps is not None:
            return self._stamps[k]
        return k * self._nominal_period_s()

    def _read(self, k: int) -> np.ndarray | None:
        if self._video is not None:
            ok, image = self._video.read()
            return image if ok else None
        if k >= len(self._images):
            return None
        image = cv2.imread(str(self._images[k]), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"cannot decode {self._images[k]}")
        return image

    def _rewind(self) -> None:
        if self._video is not None:
            self._video.set(cv2.CAP_PROP_POS_FRAMES, 0)

    def _run(self, stop: threading.Event) -> None:
        assert self._shaper is not None
        index = 0  # frames pushed so far
        k = 0  # position in the recording
        offset_s = 0.0  # stamp offset of the current loop
        last_stamp_s = -np.inf
        pushed_in_pass = 0
        next_due = time.monotonic()
        while not stop.is_set():
            period_s = self._period_s(k)
            try:
                image = self._read(k)
            except ValueError as e:
                self._record_error("read", str(e))
                k += 1
                continue
            if image is None:
                if self._loop_play and pushed_in_pass > 0:
                    offset_s = last_stamp_s + self._nominal_period_s() - self._stamp(0)
                    k, pushed_in_pass = 0, 0
                    self._rewind()
                    continue
                self._end_threadsafe()
                return
            try:
                rgb, K = self._shaper.shape(image)
                pose = self._poses[k] if k < len(self._poses) else None
                stamp_s = offset_s + self._stamp(k)
                frame = Frame(rgb=rgb, stamp_s=stamp_s, intrinsics=K, index=index, pose_true=pose)
            except ValueError as e:
                self._record_error("read", f"{self.path} frame {k}: {e}")
                k += 1
                continue
            self._taken.clear()
            self._pushed += 1
            self._push_threadsafe(frame)
            last_stamp_s = stamp_s
            pushed_in_pass += 1
            index += 1
            k += 1
            if self._realtime:
                next_due += period_s
                delay = next_due - time.monotonic()
                if delay < -period_s:
                    next_due = time.monotonic()
                elif delay > 0:
                    stop.wait(delay)
            else:
                while not stop.is_set() and not self._taken.wait(0.05):
                    pass
