"""Hand the heap's free pages back to the operating system after a generation call (glibc's ``malloc_trim``).

glibc keeps freed memory in its heaps for reuse and returns it only from a heap's top. Generation interleaves
long-lived tensors (the turn cache's stored rows, :mod:`spacetools.policy.turn_cache`) with each call's short-lived
ones (the batch's KV cache, attention buffers), so the free memory sits between live blocks and the process's
resident size only grows. ``malloc_trim(0)`` releases every free page wherever it lies (0.1 ms a call).
Measured (``python benchmarks/bench_generation_memory.py --profile P --checkpoint C --target 60``, a sampled phase-1
teacher, 32 conversations in flight, 2 threads): peak resident size 10.23 GB without, 3.92 GB with it (2.61x), in
151 and 155 s; two such collections side by side had been OOM-killed on a 24 GB machine. Elsewhere than glibc
(macOS, musl) this does nothing.
"""

from __future__ import annotations

import ctypes
import functools
import sys

__all__ = ["release_freed_memory"]


@functools.cache
def _malloc_trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return None
    trim = getattr(libc, "malloc_trim", None)
    if trim is not None:
        trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_freed_memory() -> bool:
    """Return the heap's free pages to the system; whether any were (False where glibc is not the allocator).

    >>> isinstance(release_freed_memory(), bool)
    True
    """
    trim = _malloc_trim()
    return bool(trim(0)) if trim is not None else False
