"""Optional C++ kernels (csrc/train.cpp, csrc/infer.cpp) for the Conv-SNN on CPU: training and inference.

Training: a layer's BN (batch statistics of each timestep), K x K max pooling and LIF over all T
as one autograd node (`LIFLayer`). After the convolutions a step is dominated by memory-bound
passes (BN statistics, pooling, the pooled gradients' scatter, LIF steps), each a separate torch
op over tensors of several MB; here the forward reads each conv output once and the backward reads
it once more and writes its gradient once. The first layer's conv (one input channel) is in the
kernel too, so its full-size output is never written. The maths is that of
`convsnn.conv_bn_pool` + `lif.lif_step_fused` (tests check both backends against the reference
loop in float64).

Inference (no autograd, eval mode, BN folded into the weights): the first layer's conv + pooling,
pooling + LIF over all T in one pass (`pool_lif`), and event-driven conv2 / conv3 / fc1, whose
inputs are spikes: they add the weights of the inputs that spiked, so they cost in proportion to
the spikes (convsnn.EVENT_DRIVEN_MAX_RATE picks them or the dense ones).

The kernels are compiled on first use with torch.utils.cpp_extension (needs a C++ compiler and
ninja; ~15 s; the build is cached in a folder keyed by the source's hash, under a lock that a killed
build does not leave held: kernel_cache.py). If that fails, `extension()` returns None and `build_error()` says why;
`backend.py` decides what a model then uses. The variant (vector ISA) is the one torch's own CPU
kernels use here unless `$PEDSNN_KERNEL_ISA` (avx512, avx2, generic) asks for a narrower one, so that
e.g. the AVX2 kernels can be measured on an AVX-512 machine; `kernel_variant()` says which was built.
"""

import os
from pathlib import Path

import torch
import torch.nn.functional as F

from ..errors import PedsnnError
from ..infra import kernel_cache
from .input_conv import taps_conv

SOURCES = [Path(__file__).with_name("csrc") / name for name in ("train.cpp", "infer.cpp")]
# the kernel variants, widest first: compiler flags (the kernels' vector width follows them, csrc/common.h)
ISA_FLAGS = {"avx512": ["-mavx512f", "-mavx512bw", "-mavx512vl", "-mavx512dq", "-mavx2", "-mfma"],
             "avx2": ["-mavx2", "-mfma"],
             "generic": []}
_TORCH_CAPABILITY = {"AVX512": "avx512", "AVX2": "avx2"}  # torch.backends.cpu.get_cpu_capability()
_ext = None
_error = None  # why the build failed, in full
_variant = None  # the variant that was built, e.g. "avx2" or "avx2-serial"


def kernel_isa():
    """The kernel variant to build: $PEDSNN_KERNEL_ISA (avx512, avx2, generic, or native: the
    default), where native is the vector ISA torch's own CPU kernels use on this CPU. A variant wider
    than native is refused: its instructions would crash here."""
    native = _TORCH_CAPABILITY.get(torch.backends.cpu.get_cpu_capability(), "generic")
    want = os.environ.get("PEDSNN_KERNEL_ISA", "native").strip().lower() or "native"
    if want == "native":
        return native
    if want not in ISA_FLAGS:
        raise PedsnnError(f"PEDSNN_KERNEL_ISA: must be one of native, {', '.join(ISA_FLAGS)}, got {want!r}")
    order = list(ISA_FLAGS)
    if order.index(want) < order.index(native):
        raise PedsnnError(f"PEDSNN_KERNEL_ISA={want}: this CPU runs {native} at most "
                          f"(torch's CPU capability {torch.backends.cpu.get_cpu_capability()})")
    return want


def kernel_variant():
    """The variant of the loaded kernels ("avx512", "avx2", "generic"; "-serial" without OpenMP), or
    None when none is loaded."""
    return _variant


def extension():
    """The compiled module, or None when it cannot be built (compiled on the first call)."""
    global _ext, _error, _variant
    if _ext is not None or _error is not None:
        return _ext
    isa = kernel_isa()  # a bad PEDSNN_KERNEL_ISA is the user's error, not a failed build
    try:
        from torch.utils.cpp_extension import load

        # the build dir is named after the flags, so a cached build is never loaded on a CPU without
        # those instructions
        name = f"pedsnn_fused_{isa}"
        # OpenMP gives at::parallel_for its threads; a compiler without it (Apple's clang) builds the
        # kernels single-threaded. No FMA contraction: the backward recomputes forward values and
        # must get the same bits. TORCH_LIBRARY, no pybind11: seconds to compile.
        for omp in (["-fopenmp"], []):
            try:
                flags, lib = ["-O3", "-ffp-contract=off", *omp, *ISA_FLAGS[isa]], name if omp else f"{name}_serial"
                with kernel_cache.build_lock(kernel_cache.build_dir(SOURCES, flags, torch.__version__), lib) as folder:
                    load(name=lib, sources=[str(p) for p in SOURCES], extra_cflags=flags, extra_ldflags=omp,
                         is_python_module=False, verbose=False, build_directory=str(folder))
                _variant = isa if omp else f"{isa}-serial"
                break
            except Exception:
                if not omp:
                    raise
        _ext = torch.ops.pedsnn_fused
    except Exception as e:  # no compiler, no ninja, missing source: the torch path does the same maths
        _error = f"{type(e).__name__}: {str(e).strip() or 'no detail'}"
    return _ext


def build_error():
    """The first line of the build failure, or None."""
    return None if _error is None else _error.splitlines()[0]


XS = 7  # position of the layer's input among LIFLayer.apply's arguments


class LIFLayer(torch.autograd.Function):
    """One layer over all T: spikes s_t of LIF(pool_K(BN_t(z_t))), t = 1..T.

    x: the layer's input for all T, time-major [T*B, ...] (timestep t: rows t*B .. t*B + B - 1).
    K = 2 (conv layer): x [T*B, C_in, H, W] channels-last, z_t = conv3x3(x_t, weight); s: [T*B, C,
    H/2, W/2] channels-last. For the first layer (one input channel, 16 channels) the C++ kernel
    computes the conv itself and never writes z_t (the backward computes it again with the same
    code, so the same bits and pooling positions).
    K = 1 (FC layer): x = the z_t themselves, [T*B, C]; weight None. s: [T*B, C].
    Returns (stats, s): the per-timestep batch statistics [T, 2, C] (mean, biased variance) for the
    running-statistics update, which the caller does, and the spikes. Per timestep the kernels work
    on views of x and s; the conv's backward runs once over all T (oneDNN is faster on the larger
    batch, and it sums the weight gradient over t itself)."""

    @staticmethod
    def forward(ctx, weight, gamma, beta, K, eps, p, T, x):
        ext = extension()
        B, C, dtype = x.shape[0] // T, gamma.numel(), x.dtype
        if K == 2:
            weight = weight.contiguous(memory_format=torch.channels_last)
            s = torch.empty((T * B, C, x.shape[2] // 2, x.shape[3] // 2), dtype=dtype, memory_format=torch.channels_last)
        else:
            s = torch.empty_like(x)
        xs, ss = x.split(B), s.split(B)
        # (a clip that needs a gradient takes the general route: the first-layer kernel computes none)
        conv1 = K == 2 and x.shape[1] == 1 and C == ext.conv1_channels() and not ctx.needs_input_grad[XS]
        n = B * x[0, 0].numel() if K == 2 else B  # values per channel in one timestep's z_t
        u = [torch.empty(ss[0].numel(), dtype=dtype) for _ in range(T)]  # pooled z, for the backward
        sums = torch.zeros(T, 2, C, dtype=torch.float64)  # per t: shifted sums of z and z^2 per channel
        shifts = torch.empty(T, C, dtype=torch.float64)
        zs = []
        for t, xt in enumerate(xs):
            if conv1:
                ext.conv1_pool_stats(xt, weight, gamma, shifts[t], u[t], sums[t])
            else:
                if K == 1:
                    z = xt
                else:  # one input channel: the bits of conv1_rows (input_conv.py)
                    z = taps_conv(xt, weight, channels_last=True) if xt.shape[1] == 1 else F.conv2d(xt, weight, padding=1)
                shifts[t] = z[0, :, 0, 0] if K == 2 else z[0]  # see csrc/train.cpp pool_stats_impl
                ext.pool_stats(z, gamma, shifts[t], K, u[t], sums[t])
                zs.append(z)
        stats = ext.bn_lif(u, sums, shifts, n, gamma, beta, eps, list(ss), p.tau, p.v_th, p.v_leak)
        # the conv outputs z_t (none for the first layer's kernel; K = 1: they are x's own views), and x
        ctx.save_for_backward(weight, gamma, beta, stats, *u, *(zs if K == 2 else ()), x)
        ctx.consts = (T, K, eps, p, conv1, n)
        ctx.mark_non_differentiable(stats)
        return stats, s

    @staticmethod
    def backward(ctx, _, g_s):
        T, K, eps, p, conv1, n = ctx.consts
        weight, gamma, beta, stats, *saved = ctx.saved_tensors
        u, rest = saved[:T], saved[T:]
        x = rest[-1]
        B = x.shape[0] // T
        zs = x.split(B) if K == 1 else rest[:-1]
        fmt = torch.channels_last if K == 2 else torch.contiguous_format  # memory [b][h][w][c]
        shape = (T * B, gamma.numel(), x.shape[2] // 2, x.shape[3] // 2) if K == 2 else x.shape
        g_s = (torch.zeros(shape, dtype=stats.dtype, memory_format=fmt) if g_s is None  # s was not used
               else g_s.contiguous(memory_format=fmt))
        ext = extension()
        gy, red = ext.lif_backward(list(u), list(g_s.split(B)), stats, gamma, beta, eps, p.tau, p.v_th, p.v_leak,
                                   p.surrogate_scale)
        g_x = g_w = None
        if conv1:
            g_w = torch.stack([ext.conv1_bn_pool_backward(xt, weight, gy[t], gamma, stats[t], red[t], eps, n)
                               for t, xt in enumerate(x.split(B))]).sum(0)
        else:
            # dL/dz of all T, written per timestep into one tensor (z's shape and layout, time-major)
            g_z = torch.empty((T * B, *zs[0].shape[1:]), dtype=x.dtype, memory_format=fmt)
            for t, gz in enumerate(g_z.split(B)):
                ext.bn_pool_backward(zs[t], gy[t], gamma, stats[t], red[t], eps, K, n, gz)
            if K == 1:
                g_x = g_z
            else:
                mask = [ctx.needs_input_grad[XS], ctx.needs_input_grad[0], False]
                g_x, g_w, _ = torch.ops.aten.convolution_backward(
                    g_z, x, weight, None, [1, 1], [1, 1], [1, 1], False, [0, 0], 1, mask)
        invstd = torch.rsqrt(stats[:, 1] + eps)
        g_gamma, g_beta = (red[:, 1] * invstd).sum(0), red[:, 0].sum(0)  # sum over t of each BN_t's
        return (g_w, g_gamma, g_beta, None, None, None, None, g_x)
