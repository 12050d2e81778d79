"""glibc malloc settings for training on CPU: keep freed memory instead of giving it back to the OS.

A training step allocates and frees tens of MB of activations and gradients. With glibc's defaults
large blocks are mmap'ed and unmapped each time, and the heap top is trimmed, so every step faults
its memory in again (~12k page faults per Conv-SNN step, ~10 % of the step here). Raising the mmap
and trim thresholds makes the allocator reuse that memory, as PyTorch's CPU tuning guide obtains by
preloading jemalloc or tcmalloc. Both paths of `pedsnn bench train` run with it.
"""

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD = 32 << 20  # glibc's largest allowed value
TRIM_THRESHOLD = 2**31 - 1

_done = False


def keep_freed_memory():
    """Apply the settings once per process; True if they took effect (glibc), False elsewhere."""
    global _done
    if _done:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        _done = bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    except (OSError, AttributeError):  # not glibc (macOS, musl): nothing to tune
        _done = False
    return _done
