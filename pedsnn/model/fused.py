"""Optional C++ kernels for the training fast path: a Conv-SNN layer's BN + pooling + LIF over all T.

Why: after the convolutions, a training step is dominated by memory-bound passes (BN statistics,
pooling, the scatter of pooled gradients, LIF steps), each a separate torch op over tensors of
several MB. `csrc/fused.cpp` does a layer's per-timestep BN (batch statistics of that timestep),
K x K max pooling and LIF reading each conv output once, in cache-sized batch chunks right after
the conv, and the reverse-time backward reading it once more and writing its gradient once. The
maths is that of `convsnn.conv_bn_pool` + `lif.lif_step_fused` (tests check both backends against
the reference loop in float64).

The kernels are compiled on first use with torch.utils.cpp_extension (needs a C++ compiler and
ninja; ~10 s; the build is cached in torch's extensions dir, ~/.cache/torch_extensions, and reused
until the source changes). If that fails, `extension()` returns None and the model silently uses
the pure-PyTorch fast path after one warning per process; PEDSNN_FUSED=0 selects that path too.
"""

import os
import warnings
from pathlib import Path

import torch
import torch.nn.functional as F

SOURCE = Path(__file__).with_name("csrc") / "fused.cpp"
ENABLED = os.environ.get("PEDSNN_FUSED", "1") != "0"  # tests switch backends through this
ISA_FLAGS = {"AVX512": ["-mavx512f", "-mavx512bw", "-mavx512vl", "-mavx512dq", "-mavx2", "-mfma"],
             "AVX2": ["-mavx2", "-mfma"]}
_ext = None
_failed = False


def extension():
    """The compiled module, or None (compiled on the first call; failures warn once)."""
    global _ext, _failed
    if _ext is not None or _failed:
        return _ext
    try:
        from torch.utils.cpp_extension import load

        # vector ISA as torch's own CPU kernels use here; the build dir is named after it, so a cached
        # build is never loaded on a CPU without those instructions
        cap = torch.backends.cpu.get_cpu_capability()
        isa = ISA_FLAGS.get(cap, [])
        # registers torch.ops.pedsnn_fused (TORCH_LIBRARY, no pybind11: seconds to compile)
        # no FMA contraction: the backward recomputes forward values and must get the same bits
        load(name=f"pedsnn_fused_{cap.lower() if isa else 'generic'}", sources=[str(SOURCE)],
             extra_cflags=["-O3", "-ffp-contract=off", *isa], is_python_module=False, verbose=False)
        _ext = torch.ops.pedsnn_fused
    except Exception as e:  # no compiler, no ninja, missing source: the torch path does the same maths
        _failed = True
        warnings.warn(f"pedsnn: C++ kernels unavailable ({type(e).__name__}: {str(e).strip()[:200]}); "
                      "using the pure-PyTorch fast path", RuntimeWarning, stacklevel=2)
    return _ext


def usable(x):
    """Whether the C++ kernels apply to input x: on, CPU, float32/64, no autocast (bf16 opt-in)."""
    return (ENABLED and x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
            and not torch.is_autocast_enabled("cpu") and extension() is not None)


# Batch rows per chunk: each chunk's conv output (~2 MB) is still in cache when the fused kernel reads
# it, and in the backward dL/dz is still in cache when the conv's backward reads it.
CHUNK_BYTES = 2 << 20


def _chunks(B, per_row_bytes):
    n = max(1, min(B, CHUNK_BYTES // per_row_bytes))
    return [(b, min(B, b + n)) for b in range(0, B, n)]


class LIFLayer(torch.autograd.Function):
    """One layer over all T: spikes s_t of LIF(pool_K(BN_t(z_t))), t = 1..T.

    K = 2 (conv layer): xs = the layer's T inputs [B, C_in, H, W] channels-last, z_t = conv3x3(x_t,
    weight), computed in batch chunks, each right before its fused kernel (and in the backward
    right after it). s_t: [B, C, H/2, W/2] channels-last.
    K = 1 (FC layer): xs = the T z_t [B, C] themselves; weight None. s_t: [B, C].
    Inputs and outputs are per-timestep tensors so that no [T*B, ...] copies are needed.
    Returns (stats, *s): the per-timestep batch statistics [T, 2, C] (mean, biased variance) for
    the running-statistics update, which the caller does, and the T spike tensors."""

    @staticmethod
    def forward(ctx, weight, gamma, beta, K, eps, tau, v_th, v_leak, scale, *xs):
        ext = extension()
        T, B, dtype = len(xs), xs[0].shape[0], xs[0].dtype
        if K == 2:
            weight = weight.contiguous(memory_format=torch.channels_last)
            shape = (B, weight.shape[0], xs[0].shape[2] // 2, xs[0].shape[3] // 2)
            ss = [torch.empty(shape, dtype=dtype, memory_format=torch.channels_last) for _ in range(T)]
            z_row = weight.shape[0] * xs[0].shape[2] * xs[0].shape[3]  # values per batch row of z_t
        else:
            ss = [torch.empty_like(x) for x in xs]
            z_row = xs[0].shape[1]
        chunks = _chunks(B, z_row * xs[0].element_size())
        # the first layer's conv (one input channel) is cheap: recompute z_t in the backward instead of
        # keeping T full-size z_t (oneDNN's forward conv is deterministic: the same call on the same
        # input gives the same z_t, so the backward picks the same pooling positions)
        recompute = K == 2 and xs[0].shape[1] == 1
        P = ss[0].numel() // B  # pooled values per batch row
        u = [torch.empty(B * P, dtype=dtype) for _ in range(T)]  # pooled z, for the backward
        v = torch.empty(B * P, dtype=dtype)
        zs, stats = [], []
        for t, x in enumerate(xs):
            sums = torch.zeros(2, gamma.numel(), dtype=torch.float64)
            z_t = []
            for b0, b1 in chunks:
                z = F.conv2d(x[b0:b1], weight, padding=1) if K == 2 else x[b0:b1]
                if b0 == 0:
                    shift = (z[0, :, 0, 0] if K == 2 else z[0]).double()  # see fused.cpp pool_stats_impl
                ext.pool_stats(z, gamma, shift, K, u[t][b0 * P:b1 * P], sums)
                z_t.append(z)
            stats.append(ext.bn_lif(u[t], sums, shift, B * z_row / gamma.numel(), gamma, beta, eps, v, ss[t], t == 0,
                                    tau, v_th, v_leak))
            if not recompute:
                zs.append(z_t)
        stats = torch.stack(stats)
        ctx.save_for_backward(weight, gamma, beta, stats, *u, *(z for z_t in zs for z in z_t), *(xs if K == 2 else ()))
        ctx.consts = (T, K, eps, tau, v_th, v_leak, scale, recompute, chunks, B * z_row / gamma.numel())
        ctx.s_shape = ss[0].shape
        ctx.mark_non_differentiable(stats)
        return (stats, *ss)

    @staticmethod
    def backward(ctx, _, *g_ss):
        T, K, eps, tau, v_th, v_leak, scale, recompute, chunks, n = ctx.consts
        weight, gamma, beta, stats, *saved = ctx.saved_tensors
        u, saved = saved[:T], saved[T:]
        nz = 0 if recompute else T * len(chunks)
        zs, xs = saved[:nz], saved[nz:]
        B = ctx.s_shape[0]
        fmt = torch.channels_last if K == 2 else torch.contiguous_format  # memory [b][h][w][c]
        g_ss = [g.contiguous(memory_format=fmt) if g is not None  # None: that s_t was not used
                else torch.zeros(ctx.s_shape, dtype=stats.dtype, memory_format=fmt) for g in g_ss]
        ext = extension()
        gy, red = ext.lif_backward(list(u), g_ss, stats, gamma, beta, eps, tau, v_th, v_leak, scale)
        g_xs, g_w = [], None
        mask = [K == 2 and ctx.needs_input_grad[9], ctx.needs_input_grad[0], False]
        for t in range(T):
            g_x = []
            for i, (b0, b1) in enumerate(chunks):
                if recompute:
                    z = F.conv2d(xs[t][b0:b1], weight, padding=1)
                else:
                    z = zs[t * len(chunks) + i]
                g_z = ext.bn_pool_backward(z, gy[t, b0:b1], gamma, stats[t], red[t], eps, K, n)
                if K == 1:
                    g_x.append(g_z)
                    continue
                g_xc, g_wc, _ = torch.ops.aten.convolution_backward(
                    g_z, xs[t][b0:b1], weight, None, [1, 1], [1, 1], [1, 1], False, [0, 0], 1, mask)
                g_x.append(g_xc)
                g_w = g_wc if g_w is None else g_w.add_(g_wc)
            g_xs.append(None if g_x[0] is None else g_x[0] if len(g_x) == 1 else torch.cat(g_x))
        invstd = torch.rsqrt(stats[:, 1] + eps)
        g_gamma, g_beta = (red[:, 1] * invstd).sum(0), red[:, 0].sum(0)  # sum over t of each BN_t's
        return (g_w, g_gamma, g_beta, None, None, None, None, None, None, *g_xs)
