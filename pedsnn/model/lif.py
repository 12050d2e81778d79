"""Leaky integrate-and-fire neuron with the paper's arctangent-style surrogate gradient
(docs/model.md#lif).

One step, all layers, with `LIFParams` p:

    charge  h = v + (-(v - p.v_leak) + I) / p.tau
    spike   s = H(h - p.v_th),  H(0) = 1
    reset   v = h * (1 - s) + p.v_leak * s        (fired neurons go to v_leak, others keep h)

The paper calls the reset "soft" but its equation is the hard reset above; we implement the
equation. Backward of H is the surrogate g(x) = scale / (1 + (pi x)^2), scale = 0.3.

Gradient through the reset: the spike in the reset is *not* detached. That is what the equation
gives when it is written with autograd, as the paper describes (a custom autograd.Function, no SNN
library; snnTorch detaches the reset by default, SpikingJelly does not), so
dv/dh = (1 - s) + (v_leak - h) * g(h - v_th).

Every step function takes `(input, state, params)`: `state` is the membrane potential, None at the
start of a clip (v = 0). `lif_step` is the readable reference; `lif_step_fused` (one autograd node)
and `lif_sequence` serve the fast path; tests check they agree in float64.
"""

import math
from dataclasses import dataclass

import torch

from ..errors import PedsnnError


@dataclass(frozen=True)
class LIFParams:
    """The LIF constants of every layer (the paper's values)."""

    tau: float = 2.0
    v_th: float = 0.5
    v_leak: float = 0.0
    surrogate_scale: float = 0.3

    def __post_init__(self):
        for name in ("tau", "v_th", "v_leak", "surrogate_scale"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise PedsnnError(f"LIF parameter {name}: expected a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.tau <= 0:
            raise PedsnnError(f"LIF parameter tau: must be > 0, got {self.tau}")

    @classmethod
    def from_config(cls, cfg):
        return cls(cfg.tau, cfg.v_th, cfg.v_leak, cfg.surrogate_scale)


PAPER = LIFParams()


class SurrogateSpike(torch.autograd.Function):
    """Forward: Heaviside H(x) with H(0) = 1. Backward: scale / (1 + (pi x)^2)."""

    @staticmethod
    def forward(ctx, x, scale=0.3):
        ctx.save_for_backward(x)
        ctx.scale = scale
        return (x >= 0).to(x.dtype)

    @staticmethod
    def backward(ctx, grad_out):
        (x,) = ctx.saved_tensors
        return grad_out * surrogate_grad(x, ctx.scale), None


def surrogate_grad(x, scale=0.3):
    return scale / (1 + (math.pi * x) ** 2)


def lif_step(i, v, p=PAPER):
    """One LIF step (the readable reference). Returns (spike, v_after_reset)."""
    if v is None:
        v = torch.zeros_like(i)
    h = v + (-(v - p.v_leak) + i) / p.tau
    s = SurrogateSpike.apply(h - p.v_th, p.surrogate_scale)
    v = h * (1 - s) + p.v_leak * s
    return s, v


def _charge_fire(i, v, p, s_out=None):
    """Fast-path step without autograd: (h, s, v_new). s_out: where to write s."""
    # h = v + (i + v_leak - v) / tau as one lerp: the same number as lif_step's up to rounding
    if p.v_leak:
        i = i + p.v_leak
    h = torch.lerp(v, i, 1.0 / p.tau) if v is not None else i / p.tau
    s = torch.ge(h, p.v_th, out=s_out if s_out is not None else torch.empty_like(h))
    v_new = torch.addcmul(h, h, s, value=-1)  # h (1 - s)
    if p.v_leak:
        v_new.add_(s, alpha=p.v_leak)
    return h, s, v_new


class _LIFStepFused(torch.autograd.Function):
    """One LIF step as one autograd node (fast path). Inputs (i, v_prev or None, p); outputs (s, v)."""

    @staticmethod
    def forward(ctx, i, v, p):
        ctx.set_materialize_grads(False)
        h, s, v_new = _charge_fire(i, v, p)
        ctx.save_for_backward(h, s)
        ctx.p, ctx.has_v = p, v is not None
        return s, v_new

    @staticmethod
    def backward(ctx, g_s, g_v):
        h, s = ctx.saved_tensors
        p = ctx.p
        x = h - p.v_th
        d = torch.addcmul(torch.ones((), dtype=h.dtype, device=h.device), x, x, value=math.pi**2)  # 1 + (pi x)^2
        if g_s is None:
            g_s = torch.zeros_like(h)
        if g_v is None:
            gh = torch.div(g_s, d).mul_(p.surrogate_scale)
        else:
            # dL/dh = g * (g_s + g_v (v_leak - h)) + g_v (1 - s),  g = scale / d
            t1 = torch.addcmul(g_s, g_v, torch.rsub(h, p.v_leak))
            gh = torch.addcdiv(torch.addcmul(g_v, g_v, s, value=-1), t1, d, value=p.surrogate_scale)
        g_i = gh / p.tau
        g_vprev = gh - g_i if ctx.has_v and ctx.needs_input_grad[1] else None
        return g_i, g_vprev, None


def lif_step_fused(i, v, p=PAPER):
    """Same as `lif_step`, one autograd node, fewer memory passes."""
    return _LIFStepFused.apply(i, v, p)


def lif_sequence(currents, p=PAPER):
    """LIF from v = 0 over currents [T, ...] -> spikes [T, ...] (fused steps; plain ops without grad)."""
    if torch.is_grad_enabled() and currents.requires_grad:
        v, out = None, []
        for i in currents.unbind(0):
            s, v = lif_step_fused(i, v, p)
            out.append(s)
        return torch.stack(out, 0)
    spikes = torch.empty_like(currents)
    v = None
    for t in range(currents.shape[0]):
        _, _, v = _charge_fire(currents[t], v, p, s_out=spikes[t])
    return spikes
