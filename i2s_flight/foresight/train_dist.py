"""Data-parallel training of the ``ip2p`` foresight over several processes (GPUs, or CPU
processes with gloo), started by ``accelerate launch`` as diffusers' own training scripts
are::

    accelerate launch --multi_gpu --num_processes 4 -m i2s_flight.app.cli train-foresight \
        --data D --out O ...

(the same on a machine without GPUs, or with ``--device cpu``, runs N CPU processes over
gloo; ``torchrun --nproc_per_node N -m i2s_flight.app.cli ...`` works alike).

How the work is shared, so that N processes train the very model one process would (up
to the order of floating-point sums):

- every micro-batch is the one a single process draws (the same rows, the same seeded
  noise, timesteps and dropout, drawn at the whole batch's shape), and each process
  takes an equal slice of its rows (``batch_size`` and the VAE batch must divide by N);
- after a step's micro-batches the gradients are averaged over the processes in one
  flat all-reduce (accelerate's ``reduce``), before unscaling and clipping, so every
  process clips and steps the same gradient and the weights stay equal everywhere;
  averaging once per optimiser step, not per backward pass, is what DDP's ``no_sync``
  gives under gradient accumulation, and it works for the VAE phase too, whose model is
  used through ``encode``/``decode`` rather than ``forward``;
- the logged loss is the mean over the processes; the decision to stop on the time
  budget is taken together (any process out of time stops all);
- only the main process writes: the loss log, checkpoints, validation grids, the final
  model and the progress bar.

Without ``accelerate launch`` (``WORLD_SIZE`` unset or 1) nothing of accelerate is
imported and the trainer is the single-process one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch

from i2s_flight.foresight.train_config import TrainError


@dataclass(frozen=True)
class Shard:
    """This process's place in the run: ``rank`` of ``world`` processes."""

    rank: int = 0
    world: int = 1
    device: str | None = None  # the device accelerate gives this process (None: one process)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def rows(self, n: int, what: str) -> slice:
        """This process's slice of a batch of ``n`` items."""
        if n % self.world:
            raise TrainError(
                f"{what} {n} does not divide among {self.world} processes; "
                f"use a multiple of {self.world}"
            )
        k = n // self.world
        return slice(self.rank * k, (self.rank + 1) * k)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """The mean of ``x`` over the processes (``x`` itself for one process)."""
        if self.world == 1:
            return x
        from accelerate.utils import reduce

        out: torch.Tensor = reduce(x, reduction="mean")
        return out

    def any(self, flag: bool) -> bool:
        """True on every process when ``flag`` is true on any."""
        if self.world == 1:
            return flag
        from accelerate.utils import reduce

        device = self.device or "cpu"
        return bool(reduce(torch.tensor([float(flag)], device=device), reduction="max") > 0)

    def average_gradients(self, params: list[torch.nn.Parameter]) -> None:
        """Replace each parameter's gradient by its mean over the processes (one flat
        all-reduce for all of them)."""
        if self.world == 1:
            return
        grads = [p.grad for p in params if p.grad is not None]
        if not grads:
            return
        flat = self.mean(torch.cat([g.reshape(-1) for g in grads]))
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].view_as(g))
            offset += g.numel()

    def wait(self) -> None:
        """Every process reaches this point before any goes on."""
        if self.world > 1:
            from accelerate import PartialState

            PartialState().wait_for_everyone()


def open_shard(configured_device: str = "auto") -> Shard:
    """This process's shard: from accelerate's state under ``accelerate launch`` (or
    ``torchrun``) with several processes, else the single process. CPU processes (no GPU,
    or ``--device cpu``) talk over gloo, GPUs over NCCL."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return Shard()
    from accelerate import PartialState

    cpu = configured_device == "cpu" or not torch.cuda.is_available()
    state: Any = PartialState(cpu=cpu)
    if int(state.num_processes) <= 1:
        raise TrainError(
            f"WORLD_SIZE is {os.environ['WORLD_SIZE']} but accelerate set up one process"
        )
    device = "cpu" if cpu else str(state.device)
    return Shard(int(state.process_index), int(state.num_processes), device)


def shard_device(shard: Shard, configured: str, resolved: str) -> str:
    """The device a process trains on: the one accelerate gives it when several processes
    share the machine's GPUs and the config says only ``auto`` or ``cuda``; else the
    configured one (``resolved``)."""
    if shard.device is not None and configured in ("auto", "cuda"):
        return shard.device
    return resolved
