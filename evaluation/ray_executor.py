"""Run evaluation episodes as Ray tasks: ``i2s-flight eval door --executor ray``.

Ray already does what a home-made cluster runner would: scheduling on the nodes' CPUs,
shipping the function (cloudpickle), retries of lost workers, and futures. This is the
thin adapter that lets :func:`evaluation.pool.run_jobs` use it as it uses a thread
pool: ``submit(fn, *args)`` starts ``fn(*args)`` as a Ray task needing ``cpus_per_task``
CPUs and returns the task's result as a :class:`concurrent.futures.Future`
(``ObjectRef.future()``). Each episode stays an ``i2s-flight mission`` process with its
own embedded SITL, now started by the Ray worker that runs the task.

``address=None`` starts a local Ray instance on this machine (``num_cpus`` CPUs) and
stops it at :meth:`shutdown`; ``"auto"`` or ``"ray://HEAD:10001"`` joins a running
cluster (``ray start --head`` on the head node, ``ray start --address HEAD:6379`` on the
others) and leaves it running. Records come back to the driver, which writes them into
the results folder; the run folders (flight logs) are written where ``--out`` points on
the node that flew the episode, so give the nodes a shared ``--out`` to keep them all.
The package must be installed on every node (``pip install 'i2s-flight[ray]'``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Any

log = logging.getLogger(__name__)

RAY_EXTRA_HINT = "pip install 'i2s-flight[ray]' (or: pip install ray)"


def _call(fn: Callable[..., Any], *args: Any) -> Any:
    """The Ray task: run the job where Ray put it."""
    return fn(*args)


class RayExecutor(Executor):
    """A :class:`concurrent.futures.Executor` whose work runs as Ray tasks."""

    def __init__(
        self,
        address: str | None = None,
        *,
        num_cpus: int | None = None,
        cpus_per_task: float = 1.0,
    ) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError(f"--executor ray: Ray is not installed; {RAY_EXTRA_HINT}") from None
        self._ray = ray
        self._owned = address is None and not ray.is_initialized()
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "logging_level": logging.WARNING,
                "log_to_driver": False,  # the episodes' output is in their mission.log
                # The workers run the episodes' subprocesses with the driver's environment.
                "runtime_env": {"env_vars": _forwarded_env()},
            }
            if address is None:
                kwargs["num_cpus"] = num_cpus
            else:
                kwargs["address"] = address
            ray.init(**kwargs)
        self._task = ray.remote(num_cpus=cpus_per_task, max_retries=0)(_call)

    @property
    def cluster_cpus(self) -> int:
        return int(self._ray.cluster_resources().get("CPU", 1))

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        if kwargs:
            raise TypeError("RayExecutor.submit: keyword arguments are not supported")
        return self._task.remote(fn, *args).future()  # type: ignore[no-any-return]

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()


def _forwarded_env() -> dict[str, str]:
    """The variables that choose ports and threads for the episodes (the test suites and
    the benchmarks give each their own ranges)."""
    names = ("I2S_SITL_INSTANCES", "I2S_AGENT_PORTS", "OMP_NUM_THREADS", "I2S_TEXTURE_CACHE")
    return {k: os.environ[k] for k in names if k in os.environ}
