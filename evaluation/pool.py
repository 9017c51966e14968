"""Episodes ``--jobs`` at a time: each in a worker slot, its record saved as it finishes.

A worker slot is a number in ``0..jobs-1``, held by one episode at a time, so an episode
can take resources that belong to its slot (the reach eval's agent port range) without
racing the episodes beside it. A bug in the runner itself still ends as a recorded
failure (``Job.failed``), never as a lost episode or a stopped evaluation.

Where the jobs run is a :class:`concurrent.futures.Executor` (anything with ``submit``
returning a ``Future``): by default a thread pool on this machine (each episode is its
own ``i2s-flight mission`` process, so threads only wait), or
:class:`evaluation.ray_executor.RayExecutor` for the nodes of a Ray cluster. Records are
saved here, on the driver, as each future completes, so the folder format and resuming
are the same for both.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar


class Finished(Protocol):
    """What the progress line reads from a record."""

    @property
    def success(self) -> bool: ...
    @property
    def outcome(self) -> str: ...
    @property
    def error(self) -> str: ...
    @property
    def wall_s(self) -> float: ...


R = TypeVar("R", bound=Finished)


@dataclass(frozen=True)
class Job(Generic[R]):
    label: str  # in progress lines: "oracle seed 1000000"
    run: Callable[[int], R]  # worker slot -> the episode's record
    failed: Callable[[str], R]  # the runner's own error -> a failure record


def run_jobs(
    jobs: Sequence[Job[R]],
    workers: int,
    save: Callable[[R], object],
    progress: Callable[[str], None],
    executor: Executor | None = None,
) -> None:
    """Run every job, ``workers`` at a time, on ``executor`` (default: a thread pool of
    ``workers`` threads, shut down at the end; a given one is left to its owner);
    ``save`` each record as it comes."""
    if workers < 1:
        raise ValueError(f"--jobs must be >= 1, got {workers}")
    t0 = time.monotonic()
    done = 0
    free = list(range(workers))
    owned = executor is None
    pool = ThreadPoolExecutor(max_workers=workers) if executor is None else executor
    try:
        pending: dict[Future[R], tuple[Job[R], int]] = {}
        queue = list(jobs)
        while queue or pending:
            while queue and free:
                job, slot = queue.pop(0), free.pop(0)
                pending[pool.submit(job.run, slot)] = (job, slot)
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                job, slot = pending.pop(f)
                free.append(slot)
                try:
                    rec = f.result()
                except Exception as e:  # a bug in the runner itself: still a recorded failure
                    rec = job.failed(f"{type(e).__name__}: {e}")
                save(rec)
                done += 1
                elapsed = time.monotonic() - t0
                eta = elapsed / done * (len(jobs) - done)
                detail = f" ({rec.error[:120]})" if rec.error and not rec.success else ""
                progress(
                    f"[{done}/{len(jobs)}] {job.label}: {rec.outcome}{detail}, "
                    f"{rec.wall_s:.0f} s wall; elapsed {elapsed / 60:.1f} min, eta {eta / 60:.1f} min"
                )
    finally:
        if owned:
            pool.shutdown(wait=True, cancel_futures=True)
