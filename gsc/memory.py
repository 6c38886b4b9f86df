"""The C allocator set for planning: glibc's malloc made to keep the sampler's large freed blocks.

A plan allocates and frees tensors of a few MB hundreds of times. Above glibc's mmap threshold
each comes fresh from the kernel and is page-faulted in on first touch (about 55,000 minor faults
per plan of `gsc bench sampler`); with the threshold at its 32 MiB cap and the heap trimmed only
past 1 GiB of free top, freed blocks are reused instead (about 1,000).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
MMAP_THRESHOLD = 32 << 20  # the largest glibc accepts on 64-bit
TRIM_THRESHOLD = 1 << 30


@functools.cache
def keep_freed_memory() -> bool:
    """Set glibc's thresholds, once per process; False (nothing changed) where malloc is not glibc's."""
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
