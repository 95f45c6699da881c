"""Where training runs: ``--device auto|cpu|cuda``.

``auto`` is the first CUDA device where PyTorch sees one, else the CPU. ``cuda`` asks for a GPU
and is refused, before anything starts, where there is none — naming why (a CPU-only build of
torch, or no visible device). On a GPU the forward pass runs under bfloat16 autocast where the
GPU has bfloat16 (Ampere and later), the loss in float32; on a CPU the conv stacks take the
CPU's own paths (:mod:`policy.model.cpu`). Checkpoints hold CPU tensors wherever they were
trained (:func:`policy.checkpoint.save_checkpoint`), so a GPU-trained policy drives on a CPU and
the other way round.
"""

from __future__ import annotations

import contextlib
from contextlib import AbstractContextManager
from typing import Literal

import torch

from policy.exceptions import PolicyError

DeviceName = Literal["auto", "cpu", "cuda"]
DEVICE_NAMES: tuple[str, ...] = ("auto", "cpu", "cuda")


class DeviceUnavailable(PolicyError):
    """The device asked for is not on this machine."""


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` / ``cpu`` / ``cuda`` (or ``cuda:K``) → the device to train on.

    ``local_rank``: under torchrun, the process's GPU on its node (``cuda`` → ``cuda:local_rank``).

    Raises:
        DeviceUnavailable: ``cuda`` where PyTorch has no CUDA device, or an index past the last.
        ValueError: A name that is none of these.
    """
    base, _, index = name.partition(":")
    if base not in DEVICE_NAMES or (index and (base != "cuda" or not index.isdigit())):
        raise ValueError(f"unknown device {name!r}: choose auto, cpu or cuda (cuda:K for the K-th GPU)")
    if base == "cpu":
        return torch.device("cpu")
    available = torch.cuda.is_available()
    if base == "auto":
        return torch.device("cuda", local_rank % torch.cuda.device_count()) if available else torch.device("cpu")
    if not available:
        if torch.version.cuda is None:
            why = f"this torch ({torch.__version__}) is a CPU-only build"
            hint = "install a CUDA build of torch"
        else:
            why = f"torch {torch.__version__} (CUDA {torch.version.cuda}) sees no GPU"
            hint = "check the driver and CUDA_VISIBLE_DEVICES"
        raise DeviceUnavailable(f"--device {name}: {why}; {hint}, or train with --device cpu")
    k = int(index) if index else local_rank
    count = torch.cuda.device_count()
    if k >= count:
        raise DeviceUnavailable(f"--device {name}: this machine has {count} GPU(s) (cuda:0..cuda:{count - 1})")
    return torch.device("cuda", k)


def autocast_dtype(device: torch.device) -> torch.dtype | None:
    """bfloat16 on a GPU that has it, else None (float32; the CPU's bf16 is the model's own switch)."""
    if device.type == "cuda" and torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return None


def autocast(device: torch.device) -> AbstractContextManager:
    """The forward pass's mixed precision on ``device`` (nothing where :func:`autocast_dtype` is None)."""
    dtype = autocast_dtype(device)
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=dtype)


def describe(device: torch.device) -> str:
    """``cpu`` or ``cuda:0 (NVIDIA H100 80GB HBM3, bf16 autocast)``, for logs and benchmarks."""
    if device.type != "cuda":
        return str(device)
    precision = "bf16 autocast" if autocast_dtype(device) is not None else "float32"
    return f"{device} ({torch.cuda.get_device_name(device)}, {precision})"
