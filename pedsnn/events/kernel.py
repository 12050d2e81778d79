"""The emulator's optional C kernel (csrc/emulate.c), loaded with ctypes: no torch, no Python headers.

It does EventEmulator's per-pixel frame step (low-pass, leak, threshold counts, base update) in one
pass over the pixels instead of a dozen NumPy passes, builds the events straight into the event
array, and draws the leak's normals (`normal_from_bits`) in one vectorised pass. It also lays out
and checks the event file's HDF5 chunks (`column_chunk`, for pedsnn.events.io's writer). Same
operations, same precision, no FMA contraction: every result is bit-identical to the NumPy path's
(tests/test_events_kernel.py). Compiled on first use with the system C compiler ($CC, else cc /
gcc / clang) into the kernel cache (pedsnn.infra.kernel_cache; under a second); when no compiler works,
`load()` returns None, `build_error()` says why and the NumPy path is used.
"""

import ctypes
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..infra import kernel_cache
from ..infra.atomic import atomic_path

SOURCE = Path(__file__).with_name("csrc") / "emulate.c"
# no FMA contraction (the NumPy path rounds every product); no trapping / errno, which only lets the
# compiler vectorise the selects and sqrtf (the same results)
FLAGS = ["-O3", "-ffp-contract=off", "-fno-trapping-math", "-fno-math-errno", "-fPIC", "-shared", "-std=c99"]
NAME = "pedsnn_emulate"
_lib = None
_error = None

_u8, _f32, _f64, _i32, _i64 = (np.ctypeslib.ndpointer(t, flags="C_CONTIGUOUS")
                               for t in (np.uint8, np.float32, np.float64, np.int32, np.int64))
_any = np.ctypeslib.ndpointer(flags="C_CONTIGUOUS")
_i64_t, _int, _float = ctypes.c_int64, ctypes.c_int, ctypes.c_float
_u64 = np.ctypeslib.ndpointer(np.uint64, flags="C_CONTIGUOUS")
SIGNATURES = {
    "to_u8": (_int, [_i64_t, _f32, _u8]),
    "frame_step": (None, [_i64_t, _u8, _f64, _f64, _f64, _f64, ctypes.c_void_p, _f32, _float, _float, _f32, _f32, _int,
                          _i32, _i32, _i32, _i32, _i64]),
    "build_events": (None, [_i32, _i32, _i64_t, _i32, _i32, _i64_t, _f64, _i64_t, _i64_t, _any, _i64]),
    "column_chunk": (_int, [_any, _i64_t, _i64_t, ctypes.c_double, _u8, _u8]),
    "normal_from_bits": (None, [_u64, _i64_t, _f32, _f32]),
    "pcg64_words": (_int, [_u64, _u64, _i64_t, _u64]),
}


def _compiler():
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    raise RuntimeError("no C compiler found (set $CC or install gcc)")


AVX512 = ("avx512f", "avx512dq", "avx512vl", "avx512bw")


def _isa_flags():
    """The widest vector ISA the CPU has (AVX-512, else AVX2; the same results, more floats a step).
    The flags are part of the cache folder's name, so a build is never loaded on a CPU without them."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = set(next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), []))
    if set(AVX512) <= flags:
        return ["-mavx2", *(f"-m{f}" for f in AVX512)]
    return ["-mavx2"] if "avx2" in flags else []


def _build():
    cc = _compiler()
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.split("\n")[0]
    flags = FLAGS + _isa_flags()
    folder = kernel_cache.build_dir([SOURCE], flags, f"{cc} {version}")
    lib = folder / f"{NAME}.so"
    with kernel_cache.build_lock(folder, NAME, notice=False):
        if not lib.exists():
            with atomic_path(lib) as tmp:  # a killed build never leaves a half-written library
                r = subprocess.run([cc, *flags, str(SOURCE), "-o", str(tmp), "-lm"], capture_output=True, text=True)
                if r.returncode != 0:
                    raise RuntimeError(f"{cc} failed: {(r.stderr or r.stdout).strip()}")
    handle = ctypes.CDLL(str(lib))
    for name, (restype, argtypes) in SIGNATURES.items():
        fn = getattr(handle, name)
        fn.restype, fn.argtypes = restype, argtypes
    return handle


def load():
    """The compiled kernel (ctypes library), or None when it cannot be built (built on the first call)."""
    global _lib, _error
    if _lib is None and _error is None:
        try:
            _lib = _build()
        except Exception as e:  # no compiler, unwritable cache, failed build: the NumPy path does the same
            _error = f"{type(e).__name__}: {str(e).strip() or 'no detail'}"
    return _lib


def build_error():
    """The first line of the build failure, or None."""
    return None if _error is None else _error.splitlines()[0]
