"""Heap settings of the actor processes: keep freed memory instead of handing it back to the OS after every call."""

import ctypes
import ctypes.util
import functools

# glibc's mallopt parameters (malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
# Allocations below this come from the heap (glibc's own upper bound of its dynamic threshold on 64-bit).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
# Freed memory at the top of the heap is returned to the OS only beyond this.
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024


@functools.cache
def keep_freed_heap() -> bool:
    """
    Make glibc keep freed heap memory in this process (idempotent; a no-op where the C library has no ``mallopt``).

    With glibc's adaptive thresholds a Ray actor gave its heap back to the OS after every Bellman-updater batch and
    faulted the batch's temporaries in again the next time (kernel time measured in docs/lab/distributed.md). Fixed
    thresholds stop that at the cost of keeping up to ``TRIM_THRESHOLD_BYTES`` of freed memory mapped.

    :return: Whether both settings were applied.
    """
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    mallopt = getattr(ctypes.CDLL(name), "mallopt", None)
    if mallopt is None:
        return False
    trim = mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    mmap = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    return bool(trim == 1 and mmap == 1)
