"""What this CPU can run: the one place the code asks (training, inference, tests, benchmarks, CI).

The convolutions take two speed paths that not every x86 host can execute: bfloat16
convolutions need oneDNN's bf16 kernels (AVX-512 BW/VL/DQ, or AVX-NE-CONVERT; fast with
AVX-512 BF16 or AMX), and the fused convolution + activation calls need a torch build with
oneDNN. An AMD EPYC host with AVX2 only has the second and not the first: there the code runs
float32 throughout. Callers ask through this module's functions (looked up on the module, so a
test can make a CPU report no bf16 with ``monkeypatch.setattr(cpu, "bf16_supported", ...)``).
"""

from __future__ import annotations

import functools
import platform
from pathlib import Path

import torch


@functools.cache
def _mkldnn_bf16() -> bool:
    try:
        return bool(torch.backends.mkldnn.is_available()) and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def bf16_supported() -> bool:
    """True where oneDNN runs bfloat16 convolutions on this CPU (AVX-512 BW/VL/DQ or AVX-NE-CONVERT)."""
    return _mkldnn_bf16()


def bf16_missing_reason() -> str:
    """Why bfloat16 convolutions do not run here (a test's skip reason), naming what is missing."""
    return (f"needs bfloat16 convolutions (oneDNN bf16: AVX-512 BW/VL/DQ or AVX-NE-CONVERT); this CPU "
            f"({cpu_model_name()}) offers {torch.backends.cpu.get_cpu_capability()} without them")


@functools.cache
def cpu_model_name() -> str:
    """The processor's marketing name (``/proc/cpuinfo``'s model name), else the platform's."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _flag(name: str) -> bool:
    probe = getattr(torch.cpu, name, None)
    try:
        return bool(probe()) if probe is not None else False
    except RuntimeError:
        return False


@functools.cache
def _fused_ops_in_build() -> bool:
    ops = torch.ops.mkldnn
    return (torch.backends.mkldnn.is_available() and hasattr(ops, "_convolution_pointwise")
            and hasattr(ops, "_convolution_transpose_pointwise"))


def fused_convolutions_available() -> bool:
    """True where oneDNN's convolution + activation ops are in this torch build (CPU builds
    with mkldnn) and oneDNN is not switched off (``torch.backends.mkldnn.flags``)."""
    return torch.backends.mkldnn.enabled and _fused_ops_in_build()


def host_features() -> dict[str, object]:
    """The CPU facts the code acts on, for benchmarks' JSON and CI's first line."""
    return {
        "cpu_model": cpu_model_name(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "avx2": _flag("_is_avx2_supported"),
        "avx512": _flag("_is_avx512_supported"),
        "avx512_bf16": _flag("_is_avx512_bf16_supported"),
        "amx": _flag("_is_amx_tile_supported"),
        "bf16_convolutions": bf16_supported(),
        "fused_convolutions": fused_convolutions_available(),
    }


def host_line() -> str:
    """:func:`host_features` as one ``key=value`` line (CI prints it first)."""
    return " ".join(f"{key}={value}" for key, value in host_features().items())
