"""Where bfloat16 pays: on CUDA GPUs that compute it, and on CPUs with AVX-512 (or AMX) through oneDNN.

Elsewhere it is emulated, and slower than float32 by far. Measured on a 2-core AMD EPYC with AVX2 only
(torch 2.13): the 128² encoder on 50 RoIs takes 7.6 s in bf16 autocast and 1.2 s in float32; a cpu-preset
training step, 4.6 s against 0.17 s; the codebook matmul of 100 codes against 191,808, 1.8 s against 0.07 s.
On an AMX machine the same bf16 encoder runs ~5× faster than float32; on a 2-core AMD EPYC with AVX-512 BF16 and
no AMX (2026-12-20) 2× (0.77 s against 1.55 s, 2 threads), and a cpu-preset network step (64², batch 64) 1.4×
(0.097 s against 0.136 s). So every "use bfloat16" setting of rbpf
means "use bfloat16 where the device computes it natively", and falls back to float32 elsewhere:
:func:`compute_dtype` decides, in one place.
"""

from __future__ import annotations

import functools
import logging

import torch

__all__ = ["native_bf16", "compute_dtype", "training_precision", "usable_device"]

log = logging.getLogger(__name__)


def usable_device(value, field: str = "device", here: bool = True) -> torch.device:
    """``value`` as a :class:`torch.device`, or a one-line ValueError naming ``field``: a misspelt device
    (``gpu``), and with ``here`` ``cuda`` (``cuda:1``) where torch sees no (or fewer) CUDA GPUs on this machine."""
    try:
        device = torch.device(value)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"{field}={value!r} is not a device; expected cpu, cuda or cuda:<index> ({exc})") from None
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"{field}={value!r}: rbpf runs on cpu or cuda devices")
    if device.type == "cuda" and here:
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if (device.index or 0) >= count:
            raise ValueError(f"{field}={value} but torch sees {count} CUDA GPU(s) on this machine "
                             f"(torch {torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); use {field}=cpu")
    return device


@functools.lru_cache(maxsize=None)
def _native_bf16(kind: str, index: int | None) -> bool:
    if kind == "cuda":  # bf16 tensor cores: compute capability 8.0 (Ampere) and newer, not the emulation
        return torch.cuda.is_available() and torch.cuda.get_device_capability(index) >= (8, 0)
    if kind == "cpu":
        try:  # oneDNN's own test: AVX-512 BW/VL/DQ (or AVX-NE-CONVERT), as its bf16 kernels need
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            return torch.backends.cpu.get_cpu_capability() not in ("DEFAULT", "NO AVX", "AVX2", "ZVECTOR", "VSX")
    return False


def native_bf16(device="cpu") -> bool:
    """Whether ``device`` computes bfloat16 natively (a CUDA GPU with bf16, a CPU with AVX-512 or AMX)."""
    device = torch.device(device)
    return _native_bf16(device.type, device.index)


def compute_dtype(bf16: bool, device="cpu") -> torch.dtype:
    """``torch.bfloat16`` when ``bf16`` is asked for and ``device`` computes it natively, else ``torch.float32``
    (logged once per device)."""
    if not bf16:
        return torch.float32
    if native_bf16(device):
        return torch.bfloat16
    _warn_once(str(torch.device(device)))
    return torch.float32


@functools.lru_cache(maxsize=None)
def _warn_once(device: str) -> None:
    log.info(f"bfloat16 asked for on {device}, which emulates it "
             f"(CPU capability {torch.backends.cpu.get_cpu_capability()}): float32 instead")


def training_precision(precision, accelerator: str = "cpu"):
    """Lightning's ``precision`` for ``accelerator``: a bfloat16 setting (``bf16-mixed``, ``bf16-true``, …) becomes
    ``32-true`` on a CPU that emulates bfloat16; anything else is returned as given."""
    on_cpu = str(accelerator) == "cpu" or (str(accelerator) == "auto" and not torch.cuda.is_available())
    if on_cpu and str(precision).startswith("bf16") and not native_bf16("cpu"):
        _warn_once("cpu")
        return "32-true"
    return precision
