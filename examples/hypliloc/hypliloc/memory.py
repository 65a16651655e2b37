"""Process memory settings for the numpy-heavy workers (the simulator's ray casting).

glibc's ``malloc`` hands a large block (above its mmap threshold, 128 KiB at first and raised as such blocks are
freed) to the kernel with ``mmap`` and gives it back with ``munmap`` when it is freed, and it trims the heap's free
top above its trim threshold. numpy allocates every temporary array with ``malloc``: a scan's ray casting makes
hundreds of temporaries of 1-2 MB, and each new one starts on fresh pages that the kernel must fault in and zero.
On the project's 2-core VMs that kernel time was about a third of the simulator's CPU time (38 scans of the
default city in one process: 0.69 s of system time beside 1.77 s of user time, 34 ms a scan; with the settings
below 0.05 s and 19 ms a scan, the scans' bytes unchanged).

:func:`keep_freed_memory` raises both thresholds, so freed blocks stay in the process and are reused: the process
keeps up to ``TRIM_THRESHOLD`` bytes of freed memory instead of returning them to the system.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "keep_freed_memory"]

#: ``mallopt`` parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

#: blocks below this many bytes come from the heap, not from their own mmap: 32 MiB, the largest value glibc
#: accepts on a 64-bit system (``DEFAULT_MMAP_THRESHOLD_MAX``)
MMAP_THRESHOLD = 32 * 1024 * 1024

#: free heap memory kept by the process before glibc returns the top of the heap to the system: 1 GiB
TRIM_THRESHOLD = 1024 * 1024 * 1024


def keep_freed_memory() -> bool:
    """Set this process's glibc ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` to :data:`MMAP_THRESHOLD` and
    :data:`TRIM_THRESHOLD` (see the module docstring). Returns whether both were set: False, and nothing changes,
    where the C library is not glibc (macOS, Windows, musl) or refuses a value. Forked children inherit the
    setting; spawned ones must call this themselves."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
