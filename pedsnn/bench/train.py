"""Model benchmarks for `pedsnn bench train|stream` (sections of the bench JSON).

train: one training step = forward, class-weighted cross-entropy, backward, gradient-norm clip 1.0,
AdamW, on a batch of 32 clips (T = 9, 64x64) with 2 threads, for the per-timestep reference loop
(backend `reference`) and the fast path (backend `auto`) side by side in one process: both models start from the same
weights, warm up, then alternate step by step so that load changes on the machine hit both alike;
clips/s is taken from each one's median step. Then the same on one thread by CPU time
(`one_thread_cpu`): a shared host's other jobs stretch wall time, most of all for the reference's
thousands of small multi-threaded ops, but hardly the CPU time a step itself uses. Beside the speed,
the float64 check: the largest absolute difference between the two paths in logits, parameter
gradients and BN running statistics (train and eval mode, a small batch).

stream: `StreamingPredictor.push` one frame at a time on one thread, after the window is full:
frames/s and the per-push latency percentiles, beside the same predictor on the pure-PyTorch path;
also by CPU time.

Both sections say which machine and which C++ kernel variant gave them (`machine`): the CPU model,
its vector ISA, torch's CPU capability and the kernels' variant, which $PEDSNN_KERNEL_ISA can narrow
(e.g. avx2 on an AVX-512 machine) so that each variant is measured (pedsnn/model/cpp.py).
"""

import copy
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import PedsnnError
from ..infra.runtime import keep_freed_memory
from ..model import convsnn, cpp
from ..model.convsnn import ConvSNN
from ..model.stream import StreamingPredictor

BATCH, T, PAPER_EPOCH_CLIPS = 32, 9, 55_710
STREAM_FRAMES, STREAM_WARMUP = 600, T + 20  # stream: frames timed by default, frames pushed before


def dvs_like_clips(batch, T, generator, dtype=torch.float32):
    """Clips shaped like DVS SOURCE frames / 255: mostly neutral (127), some ON (255) / OFF (0)."""
    u = torch.rand(batch, T, 1, 64, 64, generator=generator)
    x = torch.full_like(u, 127.0)
    x[u < 0.06] = 0.0
    x[u > 0.94] = 255.0
    return (x / 255).to(dtype)


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def _train_step(model, opt, forward, x, y, weight):
    opt.zero_grad(set_to_none=True)
    loss = F.cross_entropy(forward(x), y, weight=weight)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()


def float64_differences(device="cpu", batch=4, T=4, seed=0):
    """Max |fast - reference| in float64 (train mode then eval mode, a backward pass each):
    {"logits", "grads", "bn_running_stats"}. BN affine and running stats are randomised (negative
    gammas included) so that every branch of the fast path is exercised."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    fast = ConvSNN().double().to(device)
    with torch.no_grad():
        for bn in (fast.bn1, fast.bn2, fast.bn3, fast.bn_fc):
            bn.weight.copy_(torch.rand(bn.weight.shape, generator=g, dtype=torch.float64) * 3 - 1.5)
            bn.bias.copy_(torch.rand(bn.bias.shape, generator=g, dtype=torch.float64) - 0.5)
            bn.running_mean.copy_(torch.rand(bn.running_mean.shape, generator=g, dtype=torch.float64) - 0.5)
            bn.running_var.copy_(torch.rand(bn.running_var.shape, generator=g, dtype=torch.float64) + 0.5)
    ref = copy.deepcopy(fast)
    x = dvs_like_clips(batch, T, g, torch.float64).to(device)
    diff = {"logits": 0.0, "grads": 0.0, "bn_running_stats": 0.0}
    for train in (True, False):
        fast.train(train)
        ref.train(train)
        for m in (fast, ref):
            m.zero_grad(set_to_none=True)
        a, b = fast.forward_fast(x), ref.forward_reference(x)
        w = torch.randn(a.shape, generator=g, dtype=torch.float64).to(device)
        (a * w).sum().backward()
        (b * w).sum().backward()
        diff["logits"] = max(diff["logits"], (a - b).abs().max().item())
        diff["grads"] = max(diff["grads"], max((p.grad - q.grad).abs().max().item()
                                               for p, q in zip(fast.parameters(), ref.parameters())))
        diff["bn_running_stats"] = max(diff["bn_running_stats"], max(
            (p.double() - q.double()).abs().max().item() for p, q in zip(fast.buffers(), ref.buffers())))
    return diff


def bench_train(device="cpu", quick=False, threads=2, steps=None):
    device = torch.device(device)
    keep_freed_memory()  # as pedsnn train does
    old_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        g = torch.Generator().manual_seed(0)
        torch.manual_seed(0)
        x = dvs_like_clips(BATCH, T, g).to(device)
        y = torch.randint(0, 2, (BATCH,), generator=g).to(device)
        weight = torch.tensor([0.8949, 1.1331], device=device)
        ref = ConvSNN(backend="reference", device=device).to(device).train()
        fast = copy.deepcopy(ref)
        fast.backend = ConvSNN(device=device).backend
        runs = {}
        for name, m in (("reference", ref), ("fast", fast)):
            opt = torch.optim.AdamW(m.parameters(), lr=5e-3, betas=(0.9, 0.999), eps=1e-8, weight_decay=1e-4,
                                    fused=True)  # as pedsnn train
            runs[name] = (m, opt, m.forward_reference if name == "reference" else m.forward)
        warmup, timed = (1, 2) if quick else (2, steps or 8)
        wall = _alternate(runs, warmup, timed, time.perf_counter, lambda: _sync(device), x, y, weight)
        ref_cps, fast_cps = BATCH / wall["reference"], BATCH / wall["fast"]
        cpu = None
        if device.type == "cpu":  # CPU time on one thread: what a loaded host does not distort
            torch.set_num_threads(1)
            cpu = _alternate(runs, 1, 2 if quick else 4, time.process_time, lambda: None, x, y, weight)
            torch.set_num_threads(threads)
        diff = float64_differences(device)
    finally:
        torch.set_num_threads(old_threads)
    return {
        "train": {
            "threads": threads,
            "batch": BATCH,
            "T": T,
            "device": str(device),
            "reference_clips_per_s": round(ref_cps, 2),
            "fast_clips_per_s": round(fast_cps, 2),
            "ratio": round(fast_cps / ref_cps, 3),
            "timed_steps": timed,
            "load_average_1min": _load(),
            "host_gflops_1thread": host_gflops(),
            "one_thread_cpu": None if cpu is None else {
                "reference_clips_per_cpu_s": round(BATCH / cpu["reference"], 2),
                "fast_clips_per_cpu_s": round(BATCH / cpu["fast"], 2),
                "ratio": round(cpu["reference"] / cpu["fast"], 3)},
            "float64_max_abs_diff": diff,
            "machine": machine(),
        },
        "epoch_estimate_s": {"paper_scale_55710_clips": round(PAPER_EPOCH_CLIPS / fast_cps, 1)},
    }


def _alternate(runs, warmup, timed, clock, sync, x, y, weight):
    """Training steps of the runs {name: (model, optimiser, forward)} in alternating order, so that
    load changes on the machine hit all alike -> {name: median seconds of the timed steps by clock}."""
    times = {name: [] for name in runs}
    for i in range(warmup + timed):
        for name in (list(runs) if i % 2 == 0 else list(runs)[::-1]):
            m, opt, fwd = runs[name]
            sync()
            t0 = clock()
            _train_step(m, opt, fwd, x, y, weight)
            sync()
            if i >= warmup:
                times[name].append(clock() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def moving_blob_frames(n, seed=0):
    """A DVS-like stream: an ON/OFF edge pair of a blob walking across a neutral background."""
    rng = np.random.default_rng(seed)
    frames = np.full((n, 64, 64), 127, np.uint8)
    for i in range(n):
        c = 8 + (i * 2) % 48
        frames[i, 20:50, c:c + 3] = 255
        frames[i, 20:50, max(0, c - 6):c - 3] = 0
        noise = rng.random((64, 64))
        frames[i][noise < 0.01] = 0
        frames[i][noise > 0.99] = 255
    return frames


def bench_stream(device="cpu", quick=False, n_frames=None, model=None, frames=None, rounds=5, source=None):
    """`model` (default: the seeded random initialisation) and `frames` (uint8 [N, 64, 64], default:
    moving_blob_frames; `source` names them in the result) can be given: the event-driven layers'
    cost follows the spike rates, which are reported. The timed frames are replayed in `rounds`
    parts, alternating with the baseline (the same predictor on the pure-PyTorch path, the C++
    kernels off); frames_per_s is the median part's rate (the host's noise hits single parts)."""
    device = torch.device(device)
    old_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        trained = model is not None
        model = (model or ConvSNN()).to(device).eval()
        n = n_frames or (60 if quick else STREAM_FRAMES)
        frames = moving_blob_frames(STREAM_WARMUP + n) if frames is None else np.asarray(frames)[:STREAM_WARMUP + n]
        if len(frames) < STREAM_WARMUP + rounds:
            raise PedsnnError(f"{source or 'frames'}: {len(frames)} DVS frames; the stream benchmark needs at "
                              f"least {STREAM_WARMUP + rounds}")
        n = len(frames) - STREAM_WARMUP
        baseline = copy.deepcopy(model)
        baseline.backend = "torch"
        fast, base = StreamingPredictor(model, T=T), StreamingPredictor(baseline, T=T)
        _replay(base, frames[:STREAM_WARMUP])  # fill the windows and warm up
        _replay(fast, frames[:STREAM_WARMUP])
        lat, rates_fast, rates_base, cpu_fast, cpu_base = [], [], [], [], []
        for chunk in np.array_split(frames[STREAM_WARMUP:], rounds):
            c0 = time.process_time()
            rates_fast.append(len(chunk) / sum(_replay(fast, chunk, lat)))
            c1 = time.process_time()
            rates_base.append(len(chunk) / sum(_replay(base, chunk)))
            cpu_fast.append(len(chunk) / max(c1 - c0, 1e-9))
            cpu_base.append(len(chunk) / max(time.process_time() - c1, 1e-9))
        with torch.no_grad():
            clips = torch.from_numpy(frames[STREAM_WARMUP:]).to(device).float().div(255)
            clips = clips[: len(clips) // T * T].view(-1, T, 1, 64, 64)
            spike_rates = model.spike_rates(clips)
    finally:
        torch.set_num_threads(old_threads)
    lat = np.array(lat) * 1e3
    fps, base_fps = statistics.median(rates_fast), statistics.median(rates_base)
    fps_cpu, base_fps_cpu = statistics.median(cpu_fast), statistics.median(cpu_base)
    return {
        "stream": {
            "frames_per_s": round(fps, 1),
            "frames_per_s_rounds": [round(r, 1) for r in rates_fast],
            "latency_ms_p50": round(float(np.percentile(lat, 50)), 3),
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 3),
            "baseline_torch_path_frames_per_s": round(base_fps, 1),
            "ratio": round(fps / base_fps, 3),
            "frames_per_cpu_s": round(fps_cpu, 1),  # by CPU time: what a loaded host hardly distorts
            "baseline_frames_per_cpu_s": round(base_fps_cpu, 1),
            "ratio_cpu": round(fps_cpu / base_fps_cpu, 3),
            "threads": 1,
            "T": T,
            "device": str(device),
            "frames": n,
            "model": "trained" if trained else "random init (seed 0)",
            "frames_source": source or "moving_blob_frames",
            "spike_rates": {k: round(v, 4) for k, v in spike_rates.items()},
            "event_driven_max_rate": convsnn.EVENT_DRIVEN_MAX_RATE,
            "load_average_1min": _load(),
            "machine": machine(),
        }
    }


def _replay(sp, frames, latencies=None):
    """Push frames one at a time; returns the per-push times (s), also appended to `latencies`."""
    times = []
    for f in frames:
        t0 = time.perf_counter()
        sp.push(f)  # returns a Python float: on CUDA that synchronises
        times.append(time.perf_counter() - t0)
    if latencies is not None:
        latencies.extend(times)
    return times


ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512_bf16", "amx_tile")


def machine():
    """{cpu_model, cpu_isa (those of ISA_FLAGS the CPU has), torch_cpu_capability, kernel_variant (the
    C++ kernels built, None if none), kernel_isa_env ($PEDSNN_KERNEL_ISA), torch, cpu_count}."""
    model, flags = platform.processor() or None, set()
    try:  # Linux
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    cpp.extension()
    return {"cpu_model": model, "cpu_isa": [f for f in ISA_FLAGS if f in flags],
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "kernel_variant": cpp.kernel_variant(), "kernel_isa_env": os.environ.get("PEDSNN_KERNEL_ISA"),
            "torch": torch.__version__, "cpu_count": os.cpu_count()}


def host_gflops(n=1024, reps=20):
    """float32 GFLOP/s of an n x n matmul on one thread, now: how fast this host runs at the moment.
    A shared host slows down by tens of percent without any load of its own (measured here: 177
    and 129 GFLOP/s on 2 threads half an hour apart), so two runs' absolute numbers compare only beside it."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a, b = torch.randn(n, n), torch.randn(n, n)
        a @ b
        t0 = time.perf_counter()
        for _ in range(reps):
            a @ b
        return round(2 * n**3 * reps / (time.perf_counter() - t0) / 1e9, 1)
    finally:
        torch.set_num_threads(old)


def _load():
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None
