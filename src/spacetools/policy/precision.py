"""Mixed precision for training forwards: float32 weights, matrix products in bfloat16 (``torch.autocast``).

On a CPU with AVX512-BF16 (AMD Zen 4, Intel Sapphire Rapids and later) a bfloat16 matrix product runs ~2.5x a
float32 one, and a training forward+backward of the default policy ~1.2-1.4x (``benchmarks/bench_precision.py``).
The weights, the optimiser and the log-softmax stay in float32; autocast casts each product's inputs. Generation
is left in float32: decoding is many small products, where the casts cost more than they save (0.5x, measured by
the same benchmark), and greedy tokens would drift from the float32 ones.

A phase's ``autocast`` key (``TrainPhaseConfig``, ``BaseModelConfig``) takes ``"bfloat16"``, ``"none"`` (float32
throughout) or ``"auto"``: bfloat16 where the device computes it natively (a CUDA GPU that supports it, a CPU with
AVX512-BF16 or AMX), float32 elsewhere, where bfloat16 is emulated and slower. float16 is not offered: without a
gradient scaler its small gradients underflow. The autocast state is per thread, so the context is entered where
the forward runs. Importing this module imports no torch (a profile's validation checks the key without it).
"""

from __future__ import annotations

import contextlib
import functools
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

logger = logging.getLogger(__name__)

#: The values a profile's ``autocast`` key takes.
AUTOCAST_CHOICES = ("none", "bfloat16", "auto")


@functools.cache
def native_bfloat16(device_type: str = "cpu") -> bool:
    """Whether ``device_type`` computes bfloat16 products natively (CPU: the avx512_bf16 or amx_bf16 flag)."""
    import torch

    if device_type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if device_type != "cpu":
        return False
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:  # not Linux: no way to tell here, so no autocast
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def autocast_dtype(name: str | None, device_type: str = "cpu") -> torch.dtype | None:
    """The dtype ``name`` means on ``device_type``, or None for no autocast.

    >>> import torch
    >>> autocast_dtype("bfloat16"), autocast_dtype("none"), autocast_dtype(None)
    (torch.bfloat16, None, None)
    >>> autocast_dtype("auto") in (torch.bfloat16, None)
    True
    """
    import torch

    if name in (None, "none"):
        return None
    if name not in AUTOCAST_CHOICES:
        raise ValueError(f"autocast must be one of {', '.join(AUTOCAST_CHOICES)}, got {name!r}")
    if name == "auto":
        return torch.bfloat16 if native_bfloat16(device_type) else None
    return torch.bfloat16


def _device_type(model_or_device: Any) -> str:
    import torch

    if isinstance(model_or_device, (str, torch.device)):
        return torch.device(model_or_device).type
    return next(model_or_device.parameters()).device.type


def describe(name: str | None, model_or_device: Any = "cpu") -> str:
    """What ``name`` resolves to here, for a log line (``"bfloat16 autocast"`` or ``"float32"``)."""
    dtype = autocast_dtype(name, _device_type(model_or_device))
    return "float32" if dtype is None else f"{str(dtype).removeprefix('torch.')} autocast"


def autocast(model_or_device: Any, name: str | None):
    """A context in which forwards run under autocast to ``name`` on the model's device (a no-op for "none").

    >>> import torch
    >>> layer = torch.nn.Linear(4, 4)
    >>> with autocast(layer, "bfloat16"):
    ...     out = layer(torch.ones(1, 4))
    >>> out.dtype, layer.weight.dtype
    (torch.bfloat16, torch.float32)
    >>> with autocast(layer, "none"):
    ...     layer(torch.ones(1, 4)).dtype
    torch.float32
    """
    import torch

    device_type = _device_type(model_or_device)
    dtype = autocast_dtype(name, device_type)
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device_type, dtype=dtype)


__all__ = ["AUTOCAST_CHOICES", "autocast", "autocast_dtype", "describe", "native_bfloat16"]
