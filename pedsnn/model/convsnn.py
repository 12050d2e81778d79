"""The paper's Conv-SNN (docs/model.md#architecture): three ConvLIF blocks, an FC-LIF layer and a linear readout.

Per timestep t on a 1x64x64 frame:
    ConvLIF-1 Conv(1->16, 3x3, pad 1, no bias) + BN2d + MaxPool 2 + LIF -> 16x32x32
    ConvLIF-2 Conv(16->32)                     + BN2d + MaxPool 2 + LIF -> 32x16x16
    ConvLIF-3 Conv(32->64)                     + BN2d + MaxPool 2 + LIF -> 64x8x8
    flatten 4096 -> FC-LIF Linear(4096->256) + BN1d + LIF -> output Linear(256->2)
Logits = mean over t of the output layer; 1,073,266 trainable parameters. `pool="avg"` (config
key `pool`) pools by 2x2 average instead, which NIR can express (export.py); the C++ kernels do
max pooling only, so such a model runs the torch backend (backend.py).

Padding (docs/model.md#padding): the convs zero-pad, and beside a frame's 127/255 no-event grey a
zero is an OFF edge all round it, so lif1's border ring fires without any event. `pad_mode="neutral"`
(config key `pad_mode`) feeds conv1 frame - 127/255 instead (`centre`): a no-event pixel is then 0,
the padding's own value, in every path (reference, training, eval, C++ kernels, streaming, export).

Max-pooling ties (docs/model.md#ties): a window's pooled gradient goes to the first position, in
row-major order, holding its maximum, in every path (torch's max_pool2d, which the reference and
the torch path use, picks that one; the C++ backward selects it explicitly). DVS frames have three
levels, so exact ties are common, and the rule only gives every path the same answer if tied values
have the same bits at every pixel: the first layer's conv is therefore `input_conv` (input_conv.py:
a fixed order of IEEE operations, the C++ kernels' too); the spike-fed layers' products are exact.

Two implementations of one function (tests/test_model_equivalence.py checks them against each
other in float64: outputs, gradients and BN running statistics):

- `forward_reference`: the readable loop over t, calling each BN module once per timestep, so BN
  normalises each timestep's batch with that timestep's statistics and updates its running
  statistics T times per forward, in order t = 1..T. This is the definition.
- the fast path (backends `torch` and `cpp`, see backend.py):
  * training: layer by layer, each layer's T timesteps one after another on channels-last
    tensors (small enough to stay cache- and allocator-friendly); conv, BN and 2x2 max pooling
    of a timestep form one autograd node with a hand-written backward (`_BNPool`: BN is applied
    after pooling, see `conv_bn_pool`); one LIF step is one autograd node (`lif_step_fused`);
    the FC layer runs all timesteps in one matmul with per-timestep BN statistics.
    With the `cpp` backend a whole layer over all T (convs, BN, pooling, LIF) is one autograd node
    of the C++ kernels in cpp.py instead (`_forward_train_cpp`); same maths, same tests.
  * evaluation: BN uses running statistics, so every layer is stateless per frame up to its LIF:
    BN is folded into the conv / linear weights and each layer runs on all B*T frames at once.
    Without autograd and with the `cpp` backend, C++ kernels run it: pooling + LIF over all T in one pass, and the
    layers fed by spikes (conv2, conv3, fc1) event-driven while few inputs spike (cpp.py).
    `StreamingPredictor` (stream.py) reuses exactly this code.
"""

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputShapeError
from . import backend as backends
from . import cpp
from .input_conv import InputConv, InputConv2d, input_conv
from .lif import PAPER, LIFParams, lif_sequence, lif_step, lif_step_fused

N_PARAMS = 1_073_266
POOLS = ("max", "avg")
CHANNELS = (1, 16, 32, 64)
LAYERS = ("lif1", "lif2", "lif3", "lif_fc")
CL = torch.channels_last
PAD_MODES = ("zero", "neutral")
# a no-event pixel of frame / 255 exactly as the datasets compute it (float32), so centring makes it 0
NEUTRAL = float(np.float32(127) / np.float32(255))


class PaperLayers(nn.Module):
    """The paper's layers and their initialisation, shared by the Conv-SNN and its ReLU twin
    (convann.py): three Conv(3x3, no bias) + BN2d blocks, Linear(4096->256) + BN1d, Linear(256->2).

    Initialisation: conv weights Kaiming-uniform (nonlinearity "relu"), linear weights
    Xavier-uniform, all biases 0, BN weight 1 / bias 0. The paper says "biases use Xavier uniform
    initialisation", which is undefined for 1-D tensors (Xavier needs a fan-in and a fan-out, and
    the convs have no bias at all), so biases start at zero.
    """

    FIRST_CONV = nn.Conv2d  # the first layer's conv module

    def __init__(self, in_channels=1, pad_mode="zero"):
        super().__init__()
        if pad_mode not in PAD_MODES:
            raise ValueError(f"pad_mode must be one of {', '.join(PAD_MODES)}, got {pad_mode!r}")
        self.pad_mode = pad_mode
        c = (int(in_channels), *CHANNELS[1:])
        self.conv1 = self.FIRST_CONV(c[0], c[1], 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c[1])
        self.conv2 = nn.Conv2d(c[1], c[2], 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c[2])
        self.conv3 = nn.Conv2d(c[2], c[3], 3, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(c[3])
        self.fc1 = nn.Linear(c[3] * 8 * 8, 256)
        self.bn_fc = nn.BatchNorm1d(256)
        self.fc_out = nn.Linear(256, 2)
        self.reset_parameters()

    def reset_parameters(self):
        for conv, _ in self.blocks():
            nn.init.kaiming_uniform_(conv.weight, nonlinearity="relu")
        for fc in (self.fc1, self.fc_out):
            nn.init.xavier_uniform_(fc.weight)
            nn.init.zeros_(fc.bias)
        for bn in (self.bn1, self.bn2, self.bn3, self.bn_fc):
            bn.reset_parameters()

    def blocks(self):
        return ((self.conv1, self.bn1), (self.conv2, self.bn2), (self.conv3, self.bn3))

    def centre(self, x):
        """What conv1 reads: the frames as given (pad_mode zero) or frame - 127/255 (neutral)."""
        return x if self.pad_mode == "zero" else x - NEUTRAL


class NoBN(nn.BatchNorm2d):
    """BN switched off (`conv_bias=False`): the identity in the shape of an eval-mode BatchNorm2d,
    weight 1, bias 0, running mean 0, running variance 1, eps 0, frozen and never in training
    mode. Every path of the model (reference, training, folded eval, C++ kernels) then runs
    unchanged and passes the conv's output through exactly (x * 1 + 0), and the folded conv bias
    is exactly 0, as hardware without conv biases (Lava-dl's import) asks."""

    def __init__(self, num_features):
        super().__init__(num_features, eps=0.0)
        self.weight.requires_grad_(False)
        self.bias.requires_grad_(False)
        self.train(False)

    def train(self, mode=True):
        return super().train(False)


class ConvSNN(PaperLayers):
    """Conv-SNN of the paper; `forward(x [B, T, 1, 64, 64] in 0..1) -> logits [B, 2]`.

    `conv_bias=False`: the three conv blocks without BN (NoBN), so the exported convs have no bias;
    the FC layer keeps its BN and bias."""

    FIRST_CONV = InputConv2d  # conv1 computed the same way in every path (input_conv.py, ties)

    def __init__(self, lif: LIFParams = PAPER, backend="auto", device="cpu", pool="max", conv_bias=True,
                 pad_mode="zero"):
        if pool not in POOLS:
            raise ValueError(f"ConvSNN pool must be one of {', '.join(POOLS)}, got {pool!r}")
        super().__init__(CHANNELS[0], pad_mode)
        self.pool = pool  # max: the paper's; avg: exportable to NIR (docs/model.md)
        self.conv_bias = bool(conv_bias)
        if not self.conv_bias:
            self.bn1, self.bn2, self.bn3 = (NoBN(c) for c in CHANNELS[1:])
        self.lif = lif
        self._backend = backends.resolve(backend, device, pool)

    @classmethod
    def from_config(cls, cfg):
        """From a pedsnn.config.Config (fields tau, v_th, v_leak, surrogate_scale, backend, device,
        pool, conv_bias, pad_mode)."""
        return cls(LIFParams.from_config(cfg), cfg.backend, cfg.device, cfg.pool, cfg.conv_bias, cfg.pad_mode)

    @property
    def backend(self):
        """The implementation that runs (backend.py); setting it resolves the name again for this
        model's pooling and where its weights are."""
        return self._backend

    @backend.setter
    def backend(self, name):
        self._backend = backends.resolve(name, self.conv1.weight.device, self.pool)

    def pool2d(self, z, k=2):
        """The model's k x k pooling (max or average), stride k."""
        return F.max_pool2d(z, k) if self.pool == "max" else F.avg_pool2d(z, k)

    def forward(self, x):
        """x [B, T, 1, 64, 64] (frames / 255) -> logits [B, 2] (mean over t of the output layer)."""
        check_input(x)
        return self.forward_reference(x) if self.backend == "reference" else self.forward_fast(x)

    # --- the definition -------------------------------------------------------------------------

    def forward_reference(self, x, spikes=None):
        """Readable per-timestep loop. `spikes`, if a dict, collects each layer's spikes per t."""
        B, T = x.shape[:2]
        v = [None] * 4  # membrane potentials, v = 0 at the start of every clip
        out = 0
        x = self.centre(x)
        for t in range(T):
            s = x[:, t]
            for k, (conv, bn) in enumerate(self.blocks()):
                s, v[k] = lif_step(self.pool2d(bn(conv(s))), v[k], self.lif)
                _record(spikes, LAYERS[k], [s])
            s, v[3] = lif_step(self.bn_fc(self.fc1(s.flatten(1))), v[3], self.lif)
            _record(spikes, LAYERS[3], [s])
            out = out + self.fc_out(s)
        return out / T

    # --- the fast path --------------------------------------------------------------------------

    def forward_fast(self, x, spikes=None, update_stats=True):
        """Same function as forward_reference; the training path in train mode, else the eval path."""
        if self.training:
            return self._forward_train(x, spikes, update_stats)
        return self.forward_eval(x, spikes=spikes)

    def _forward_train(self, x, spikes=None, update_stats=True):
        # (a batch of one goes to the torch path, whose BN raises nn.BatchNorm's error for it)
        bns = (self.bn1, self.bn2, self.bn3, self.bn_fc)
        if backends.kernels_apply(self.backend, x) and x.shape[0] > 1 and all(bn.training for bn in bns):
            return self._forward_train_cpp(x, spikes, update_stats)
        B, T = x.shape[:2]
        frames = [f.contiguous(memory_format=CL) for f in self.centre(x).unbind(1)]  # T x [B, 1, 64, 64]
        for k, (conv, bn) in enumerate(self.blocks()):
            v, out = None, []
            for t in range(T):
                s, v = lif_step_fused(conv_bn_pool(frames[t], conv, bn, update_stats, self.pool), v, self.lif)
                out.append(s)
            _record(spikes, LAYERS[k], out)
            frames = out
        # FC layer: all timesteps in one matmul, BN statistics still per timestep
        z = _f32(self.fc1(torch.stack(frames, 1).reshape(B * T, -1)), x)
        z = bn_per_timestep(self.bn_fc, z, B, T, update_stats).view(B, T, -1)
        v, out = None, []
        for t in range(T):
            s, v = lif_step_fused(z[:, t], v, self.lif)
            out.append(s)
        _record(spikes, LAYERS[3], out)
        return _f32(self.fc_out(torch.stack(out, 1)), x).mean(1)

    def _forward_train_cpp(self, x, spikes=None, update_stats=True):
        """The training path with the C++ kernels (cpp.py): each layer (conv, BN, pooling, LIF over
        all T) is one autograd node. Tensors are time-major [t][b]."""
        B, T = x.shape[:2]
        # the clip as channels-last frames: with one input channel the conv only picks its fast
        # channels-last kernel (forward and weight gradient) from these strides
        s = torch.empty((T * B, 1, 64, 64), dtype=x.dtype, memory_format=CL)
        s.copy_(self.centre(x).transpose(0, 1).reshape(T * B, 1, 64, 64))
        for k, (conv, bn) in enumerate(self.blocks()):
            s = self._lif_layer(s, T, conv.weight, bn, 2, update_stats)
            _record(spikes, LAYERS[k], s.split(B))
        # FC over all timesteps in one matmul; its weight's columns put in the (h, w, c) order of the
        # channels-last spikes, which is cheaper than reordering the spikes
        w = self.fc1.weight.view(-1, *s.shape[1:]).permute(0, 2, 3, 1).reshape(self.fc1.out_features, -1)
        z = F.linear(s.permute(0, 2, 3, 1).reshape(T * B, -1), w, self.fc1.bias)
        s = self._lif_layer(z, T, None, self.bn_fc, 1, update_stats)
        _record(spikes, LAYERS[3], s.split(B))
        return self.fc_out(s).view(T, B, -1).mean(0)

    def _lif_layer(self, x, T, weight, bn, K, update_stats):
        """cpp.LIFLayer on a layer's input for all T (time-major [T*B, ...]), plus BN's
        running-statistics update, once per timestep in order. Returns the spikes [T*B, ...]."""
        stats, s = cpp.LIFLayer.apply(weight, bn.weight, bn.bias, K, bn.eps, self.lif, T, x)
        if bn.track_running_stats and update_stats:
            n = x.numel() // T // x.shape[1]  # values per channel in one timestep's batch
            with torch.no_grad():
                for mean, var in stats:
                    _, _, _, m = _bn_call_args(bn)  # counts the batch, gives the momentum factor
                    _update_running(bn.running_mean, bn.running_var, mean, var * (n / (n - 1)), m)
        return s

    # --- evaluation: BN folded, every layer on all frames at once -------------------------------

    def eval_params(self):
        """BN (running statistics) folded into the preceding conv / linear: {name: (weight, bias)}.

        Differentiable (autograd flows back to the module's parameters). Exactly the same
        function as conv -> BN in eval mode, up to float rounding."""
        params = {}
        for k, (conv, bn) in enumerate(self.blocks()):
            a, b = _bn_affine(bn)
            params[f"conv{k + 1}"] = ((conv.weight * a.view(-1, 1, 1, 1)).contiguous(memory_format=CL), b)
        a, b = _bn_affine(self.bn_fc)
        params["fc1"] = (self.fc1.weight * a.view(-1, 1), self.fc1.bias * a + b)
        if not torch.is_grad_enabled():  # the layers fed by spikes, laid out for the event-driven kernels
            fc = params["fc1"][0].view(-1, CHANNELS[3], 8, 8)
            params["events"] = {"conv2": params["conv2"][0].permute(2, 3, 1, 0).contiguous(),
                                "conv3": params["conv3"][0].permute(2, 3, 1, 0).contiguous(),
                                "fc1": fc.permute(2, 3, 1, 0).reshape(-1, fc.shape[0]).contiguous()}
        return params

    def layer1_currents(self, frames, params=None):
        """Input currents of the first LIF layer for independent frames [N, 1, 64, 64] (eval mode):
        pool2d(bn1(conv1(frame))) -> [N, 16, 32, 32]."""
        params = params or self.eval_params()
        frames = self.centre(frames)
        if self._inference(frames) and self.conv1.out_channels == cpp.extension().conv1_channels():
            return cpp.extension().conv1_pool_eval(frames.contiguous(), *params["conv1"])
        with torch.autocast(frames.device.type, enabled=False):  # as InputConv: the input stays exact
            if torch.is_grad_enabled():  # the pooled gradient's ties need input_conv's bits
                return _channels_last(self.pool2d(input_conv(frames, *params["conv1"], channels_last=True)))
            # values only (no gradient to route): torch's conv, equal up to rounding and faster
            z = _channels_last(F.conv2d(frames.contiguous(memory_format=CL), *params["conv1"], padding=1))
            return _channels_last(self.pool2d(z))

    def forward_eval(self, x, spikes=None, params=None):
        """Eval-mode forward on all B*T frames at once (BN with running statistics), in chunks of
        clips so that each conv output stays a few MB (big fresh allocations cost more in page
        faults than the conv itself on small machines)."""
        check_input(x)
        B, T = x.shape[:2]
        params = params or self.eval_params()
        out = []
        for c in x.split(max(1, EVAL_CHUNK_FRAMES // T)):
            frames = c.transpose(0, 1).reshape(-1, *x.shape[2:])  # time-major: [t][b]
            cur = self.layer1_currents(frames, params).view(T, c.shape[0], -1, 32, 32)
            out.append(self.forward_from_layer1(cur, spikes, params))
        return torch.cat(out)

    def forward_from_layer1(self, currents, spikes=None, params=None):
        """Eval-mode forward from the first LIF layer's input currents [T, B, 16, 32, 32] -> logits [B, 2]."""
        params = params or self.eval_params()
        T, B = currents.shape[:2]
        z, K = currents.reshape(T * B, *currents.shape[2:]).contiguous(memory_format=CL), 1
        for k, name in enumerate(("conv2", "conv3", "fc1")):
            s = self._pool_lif(z, T, K)  # [T*B, C, H, W], time-major
            _record(spikes, LAYERS[k], s.view(T, B, *s.shape[1:]))
            z = self._spike_input_layer(s, name, params)
            K = 1 if name == "fc1" else 2  # a conv's 2x2 max pooling is done by the next _pool_lif
        s = self._pool_lif(z, T, K)
        _record(spikes, LAYERS[3], s.view(T, B, -1))
        return _f32(self.fc_out(s), s).view(T, B, -1).mean(0)

    def _spike_input_layer(self, s, name, params):
        """conv3x3 `name` (conv2, conv3) or fc1 of spikes s, BN folded in. In inference with the C++
        kernels and at most EVENT_DRIVEN_MAX_RATE of s spiking: event-driven (cost in proportion to
        the spikes, csrc/infer.cpp); else dense."""
        w, b = params[name]
        events = params.get("events")
        if events and self._inference(s) and float(s.sum()) <= EVENT_DRIVEN_MAX_RATE * s.numel():
            ext = cpp.extension()
            if name == "fc1":  # channels-last spikes as (h, w, c) rows: the order of events["fc1"]
                return ext.spike_linear(s.permute(0, 2, 3, 1).reshape(s.shape[0], -1), events[name], b)
            return ext.spike_conv3x3(s, events[name], b)
        if name == "fc1":
            return _f32(F.linear(s.flatten(1), w, b), s)
        return _f32(_channels_last(F.conv2d(s, w, b, padding=1)), s)

    def _pool_lif(self, z, T, K):
        """Spikes of LIF over t, from v = 0, of pool2d(z, K) for time-major z [T*B, ...]: one C++
        pass when no gradient is needed, else pooling + lif_sequence."""
        if self._inference(z):
            return cpp.extension().pool_lif(z, T, K, self.lif.tau, self.lif.v_th, self.lif.v_leak)
        if K > 1:
            z = _channels_last(self.pool2d(z, K))
        return lif_sequence(z.view(T, -1, *z.shape[1:]), self.lif).view(z.shape)

    def _inference(self, x):
        """Whether the C++ inference kernels (no backward) run on x."""
        return backends.kernels_apply(self.backend, x) and not torch.is_grad_enabled()

    @torch.no_grad()
    def spike_rates(self, x):
        """Mean spike rate per LIF layer {lif1, lif2, lif3, lif_fc} on a batch (for reports).

        Uses the model's current mode and never changes BN running statistics."""
        check_input(x)
        spikes = {}
        self.forward_fast(x, spikes=spikes, update_stats=False)
        return mean_rates(spikes)


def mean_rates(spikes):
    """{layer: mean spikes per neuron and timestep} of recorded spikes {layer: [tensors]}."""
    return {k: sum(float(s.sum()) for s in v) / sum(s.numel() for s in v) for k, v in spikes.items()}


def check_input(x, channels=1, name="ConvSNN"):
    if not torch.is_tensor(x) or x.dim() != 5 or x.shape[2] != channels or tuple(x.shape[3:]) != (64, 64):
        shape = list(x.shape) if torch.is_tensor(x) else type(x).__name__
        raise InputShapeError(f"{name} expects x of shape [B, T, {channels}, 64, 64], got {shape}")
    if x.shape[0] < 1 or x.shape[1] < 1:  # the time loop and BatchNorm need one frame of one clip
        raise InputShapeError(f"{name} needs B >= 1 clips of T >= 1 frames, got B = {x.shape[0]}, T = {x.shape[1]}")


def _record(spikes, name, ss):
    """Append the spikes of each timestep (ss: T tensors, or one tensor [T, ...]) to spikes[name]."""
    if spikes is not None:
        spikes.setdefault(name, []).extend(s.detach() for s in ss)


# Frames per chunk of the eval path (see forward_eval): its largest conv output is 128 KB a frame.
EVAL_CHUNK_FRAMES = 128
# Largest fraction of spiking inputs for which a layer runs event-driven: about where the dense layers
# get faster on uniformly random spikes (docs/benchmarks.md#measured-choices). Real spikes cluster
# around edges and movement, which favours the event-driven kernels further.
EVENT_DRIVEN_MAX_RATE = 0.3


def _f32(z, like):
    """Back to the model's dtype after a conv / linear that bf16 autocast ran in bfloat16 (the opt-in
    mixed precision: only the matmul-like ops use bf16; BN statistics and membrane potentials do not)."""
    return z if z.dtype == like.dtype else z.to(like.dtype)


def _channels_last(z):
    # a 1-input-channel conv on a single frame may come back NCHW; pooling NCHW is ~10x slower
    return z if z.is_contiguous(memory_format=CL) else z.contiguous(memory_format=CL)


def _bn_affine(bn):
    """Eval-mode BN as y = a x + b."""
    a = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
    return a, bn.bias - bn.running_mean * a


# --- BatchNorm with per-timestep statistics ---------------------------------------------------


def _bn_call_args(bn, update_stats=True):
    """What nn.BatchNorm.forward passes to F.batch_norm (including its num_batches_tracked update).

    update_stats=False: in training mode use batch statistics but leave the running ones alone."""
    factor = 0.0 if bn.momentum is None else bn.momentum
    if bn.training and bn.track_running_stats and update_stats:
        bn.num_batches_tracked.add_(1)
        factor = 1.0 / float(bn.num_batches_tracked) if bn.momentum is None else bn.momentum
    use_batch = bn.training or (bn.running_mean is None and bn.running_var is None)
    keep = (not bn.training or bn.track_running_stats) and (update_stats or not bn.training)
    rm, rv = (bn.running_mean, bn.running_var) if keep else (None, None)
    return rm, rv, use_batch, factor


def bn_per_timestep(bn, z, B, T, update_stats=True):
    """`bn` applied to each timestep's batch separately, as T calls of `bn` would do.

    z is [B*T, C] with rows in (b, t) order, so z.view(B, T*C) puts each (t, c) pair in its own BN
    channel: one F.batch_norm call computes per-timestep statistics. The running statistics are
    then updated once per timestep, in order, with nn.BatchNorm's rule (unbiased variance), and
    num_batches_tracked grows by T.
    """
    if not (bn.training or not bn.track_running_stats):  # eval: running statistics, same for every t
        return bn(z)
    C = bn.num_features
    track = bn.track_running_stats and update_stats
    # momentum 1.0 makes batch_norm write the plain batch mean / unbiased variance per (t, c)
    mean_t = torch.zeros(T * C, dtype=z.dtype, device=z.device) if track else None
    var_t = torch.ones(T * C, dtype=z.dtype, device=z.device) if track else None
    y = F.batch_norm(z.view(B, T * C), mean_t, var_t, bn.weight.repeat(T), bn.bias.repeat(T), True, 1.0, bn.eps)
    if track:
        with torch.no_grad():
            for mean, var in zip(mean_t.view(T, C), var_t.view(T, C)):
                _, _, _, m = _bn_call_args(bn)  # counts the batch, gives the momentum factor
                _update_running(bn.running_mean, bn.running_var, mean, var, m)
    return y.view(z.shape)


def _update_running(running_mean, running_var, mean, var_unbiased, m):
    # the expression of aten's batch_norm_cpu_update_stats, so float64 agrees bit for bit
    running_mean.copy_(m * mean + (1 - m) * running_mean)
    running_var.copy_(m * var_unbiased + (1 - m) * running_var)


def conv_bn_pool(s, conv, bn, update_stats=True, pool="max"):
    """MaxPool2d(2)(bn(conv(s))) for one timestep's batch: channels-last, BN+pool as one node.
    pool="avg": AvgPool2d(2)(bn(conv(s))) with plain torch ops (nn.BatchNorm's own call).

    Max pooling commutes with BN's per-channel affine map y = a z + b when a > 0, and becomes min
    pooling when a < 0 (a = gamma / std). Flipping the sign of the conv's output channels whose
    gamma is negative (exact in floating point) makes a >= 0 everywhere, so the affine map runs
    after pooling on a quarter of the values, and the pooled z are what the backward needs.
    Ties pick the first window position either way, as MaxPool2d on bn(z) does (equal z give
    equal bn(z)).
    """
    if pool == "avg":
        z = InputConv.apply(s, conv.weight, True) if s.shape[1] == 1 else _f32(F.conv2d(s, conv.weight, padding=1), s)
        rm, rv, use_batch, factor = _bn_call_args(bn, update_stats)
        z = F.batch_norm(z, rm, rv, bn.weight, bn.bias, use_batch, factor, bn.eps)
        return _channels_last(F.avg_pool2d(z, 2))
    sign = torch.where(bn.weight.detach() < 0, -1.0, 1.0).to(conv.weight.dtype)
    w = (conv.weight * sign.view(-1, 1, 1, 1)).contiguous(memory_format=CL)
    z = InputConv.apply(s, w, True) if s.shape[1] == 1 else _f32(F.conv2d(s, w, padding=1), s)
    rm, rv, use_batch, factor = _bn_call_args(bn, update_stats)
    return _BNPool.apply(z, bn.weight, bn.bias, sign, rm, rv, use_batch, factor, bn.eps)


class _BNPool(torch.autograd.Function):
    """y = MaxPool2d(2)(BN(z_true)) given the sign-flipped z = sign * z_true (see conv_bn_pool).

    Backward uses that the pooled gradient reaches one input per window: BN's two gradient
    reductions (sum gy and sum gy * xhat over the full-size map) only need the pooled positions,
    and the full-size input gradient is an affine function of z plus the scattered pooled
    gradient, so no zero-filled full-size gradient is pushed through BN's backward.

    Exact (to rounding) unless |gamma| is so small that the reference's BN output rounds to the same
    value across a window: its max-pool ties then pick the window's first position, not z's argmax.
    """

    @staticmethod
    def forward(ctx, z, weight, bias, sign, running_mean, running_var, use_batch, factor, eps):
        C = z.shape[1]
        col = (1, C, 1, 1)
        if use_batch:
            # momentum 1 into fresh buffers: the batch mean and unbiased variance, as aten computes them
            mean = torch.zeros(C, dtype=z.dtype, device=z.device)
            var_unbiased = torch.ones(C, dtype=z.dtype, device=z.device)
            _, var = torch.ops.aten.batch_norm_update_stats(z, mean, var_unbiased, 1.0)
            invstd = 1 / torch.sqrt(var + eps)
            if running_mean is not None:  # running stats are of the unflipped z: mean * sign
                _update_running(running_mean, running_var, mean * sign, var_unbiased, factor)
        else:
            mean, invstd = running_mean * sign, torch.rsqrt(running_var + eps)
        u, idx = F.max_pool2d(z, 2, return_indices=True)
        alpha = weight * sign * invstd  # >= 0
        y = torch.addcmul((bias - mean * alpha).view(col), u, alpha.view(col))
        ctx.save_for_backward(z, u, idx, weight, sign, mean, invstd)
        ctx.use_batch = use_batch
        return y

    @staticmethod
    def backward(ctx, gy):
        z, u, idx, weight, sign, mean, invstd = ctx.saved_tensors
        C = z.shape[1]
        col = (1, C, 1, 1)
        xhat_u = torch.addcmul((-mean * invstd).view(col), u, invstd.view(col))  # flipped xhat at argmax
        g_bias = gy.sum((0, 2, 3))
        g_abs_weight = (gy * xhat_u).sum((0, 2, 3))
        alpha = weight * sign * invstd
        g_scat = gy * alpha.view(col)
        if ctx.use_batch:
            n = z.numel() // C
            # dz = alpha (gy - mean(gy) - xhat mean(gy xhat)) = k1 z + k0 + scattered alpha gy
            k1 = -alpha * (g_abs_weight / n) * invstd
            k0 = -alpha * (g_bias / n) - k1 * mean
            gz = torch.addcmul(k0.view(col), z, k1.view(col))
            gz.flatten(2).scatter_add_(2, idx.flatten(2), g_scat.flatten(2))
        else:
            gz = torch.ops.aten.max_pool2d_with_indices_backward(g_scat, z, [2, 2], [2, 2], [0, 0], [1, 1], False, idx)
        return gz, g_abs_weight * sign, g_bias, None, None, None, None, None, None
