"""The C allocator's treatment of PyTorch's big CPU tensors (a process setting, not the model's).

glibc's malloc serves every block of 32 MB or more (and, with its default dynamic threshold,
many smaller ones) with a fresh ``mmap`` and gives it back with ``munmap`` when the tensor is
freed, so a training step touches its largest buffers (KFA's ``(n, C, P, k)`` maps, the
depth net's activations) as new pages every time: on 2 CPU cores 130-230 thousand page faults
and 0.35-0.75 s of kernel time a default synth step. ``reuse`` serves them from the heap and
keeps freed memory for the next step (``M_MMAP_MAX = 0``, a trim threshold of 2 GiB): 14-19
thousand page faults, 0.86-0.99x the step time (0.91x on average, alternated in one process),
peak memory +5 % (docs/dgecn_synth_measurements.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["MALLOC_MODES", "configure_malloc"]

MALLOC_MODES = ("reuse", "system")
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameters (malloc.h)
_KEEP_BYTES = 2**31 - 1  # freed memory at the heap's top kept up to this (mallopt takes an int)


def configure_malloc(mode: str) -> bool:
    """Apply ``runtime.malloc``: ``reuse`` or ``system`` (glibc's defaults, left as they are).

    Returns whether the allocator was changed: ``False`` for ``system`` and where there is no
    glibc ``mallopt`` (macOS, musl, Windows), where ``reuse`` has nothing to change.
    """
    if mode not in MALLOC_MODES:
        raise ValueError(f"runtime.malloc must be one of {'|'.join(MALLOC_MODES)}, got {mode!r}")
    if mode == "system" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, _KEEP_BYTES))
