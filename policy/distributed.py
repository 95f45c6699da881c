"""Data-parallel training over processes: ``torchrun --nproc_per_node N -m studio train ...``.

torchrun starts N copies of the command with ``RANK`` / ``WORLD_SIZE`` / ``MASTER_ADDR`` /
``MASTER_PORT`` set; :func:`from_env` joins them into one process group (gloo on CPUs, nccl on
GPUs: one GPU a process, ``LOCAL_RANK``'s; see :func:`policy.device.resolve_device`). Each
batch of ``batch_size`` sequences (the *global* batch, as in a one-process run) is drawn and
augmented the same way in every process, from the same seeded generator, and each process
trains on its share of the rows (:meth:`Ranks.share`); the model is wrapped in PyTorch's
``DistributedDataParallel``, which averages the gradients over the processes as backward runs.
Each process's loss is scaled by its share of the batch's rows, so that average is the gradient
of the whole batch's mean loss: N processes take the same optimiser steps as one process with
the same batch (tested to 1e-5). Only rank 0 validates, logs and writes checkpoints; every rank
reads them on ``--resume``. Multi-node runs are the same command with torchrun's rendezvous
(``--nnodes``, ``--rdzv-endpoint``): see docs/policy.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import torch

#: how long a process waits for the others at start-up and at each collective
TIMEOUT = timedelta(minutes=10)


@dataclass(frozen=True)
class Ranks:
    """Which of ``world_size`` training processes this is (``rank`` 0: the one that writes)."""

    rank: int = 0
    world_size: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def share(self, rows: int) -> list[int]:
        """This process's rows of a batch of ``rows`` (every ``world_size``-th, from ``rank``)."""
        return list(range(self.rank, rows, self.world_size))

    def all_reduce_sum(self, tensor: torch.Tensor) -> torch.Tensor:
        """``tensor`` summed over the processes (in place; itself when there is one process)."""
        if self.distributed:
            torch.distributed.all_reduce(tensor, op=torch.distributed.ReduceOp.SUM)
        return tensor

    def barrier(self) -> None:
        if self.distributed:
            torch.distributed.barrier()


SINGLE = Ranks()


def local_rank() -> int:
    """This process's index on its node (torchrun's ``LOCAL_RANK``; 0 outside torchrun)."""
    return int(os.environ.get("LOCAL_RANK", "0") or 0)


def from_env(device: torch.device | None = None) -> Ranks:
    """The process group torchrun describes in the environment (one process: :data:`SINGLE`),
    over nccl when ``device`` is a GPU (made this process's current one), else gloo.

    Raises:
        RuntimeError: ``WORLD_SIZE`` > 1 but the group cannot be formed (its reason).
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1") or 1)
    if world_size <= 1:
        return SINGLE
    if not torch.distributed.is_initialized():
        backend = "gloo"
        if device is not None and device.type == "cuda":
            torch.cuda.set_device(device)
            backend = "nccl"
        torch.distributed.init_process_group(backend=backend, timeout=TIMEOUT)
    return Ranks(rank=torch.distributed.get_rank(), world_size=torch.distributed.get_world_size())


def finish(ranks: Ranks) -> None:
    """Leave the process group (after the last collective)."""
    if ranks.distributed and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
