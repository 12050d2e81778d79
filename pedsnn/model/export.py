"""Export a trained Conv-SNN for other runtimes: ONNX (onnxruntime, TensorRT, ...) and NIR
(neuromorphic hardware and SNN libraries; docs/model.md).

Both exports are the eval-mode network (BN with running statistics, folded into the conv / linear
weights and biases), one DVS frame per timestep, membranes from v = 0 at the start of a clip:

- ONNX clip graph: x [B, T, 1, 64, 64] (frames / 255) -> logits [B, 2] (mean over t), T unrolled,
  the batch axis dynamic.
- ONNX step graph (streaming): (frame [B, 1, 64, 64], v1..v4) -> (logit [B, 2], v1'..v4'); T steps
  from v = 0 give per-step logits whose mean is the clip's logits.
- NIR graph: conv -> avg pool -> LIF (x3), flatten, affine -> LIF, affine; the readout (mean over
  the T timesteps of the output node) is recorded in the graph's metadata. NIR has no max
  pooling, so only models trained with `pool: avg` can be exported. `pool_as="sum"` writes the
  hardware variant: SumPool2d (what Lava-dl, SpiNNaker2, Sinabs and Norse import) with the 1/4
  of the average folded into the conv weights and bias, which is exact (a power of two).

Both files describe themselves: ONNX `metadata_props` and the NIR graph's `metadata` hold T, the
input scaling (frame / 255), the class names and what logit 1 means, the model and the pedsnn
version (`describe`).

LIF in NIR: tau dv/dt = (v_leak - v) + r I, fire when v > v_threshold, then v = v_reset. At
timestep dt, with tau_nir = tau * dt, r = 1, v_reset = v_leak, the forward-Euler step is
v <- v + (dt / tau_nir) (v_leak - v + I) = v + (-(v - v_leak) + I) / tau: pedsnn's update exactly.
The one difference: NIR fires on v > v_th, pedsnn on v >= v_th, so a membrane exactly at the
threshold spikes in pedsnn and not in NIR runtimes (a float tie; the tests keep clear of ties).

A `pad_mode: neutral` model reads frame / 255 - 127/255 in its first conv: the ONNX graphs take
frame / 255 and subtract inside; a NIR graph has no node for it, so its input is the centred frame
(metadata "input").
"""

import json
import logging
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .. import __version__
from ..errors import PedsnnError, require
from ..infra.atomic import atomic_path
from .convsnn import NEUTRAL

DT = 1e-4  # NIR timestep (seconds) the LIF time constants are given for
FORMATS = ("onnx", "nir")
POOL_AS = ("avg", "sum")  # NIR pooling node: AvgPool2d, or SumPool2d with the 1/4 in the conv
CLASS_NAMES = ("not-crossing", "crossing")  # logit 0, logit 1
STATE_SHAPES = ((16, 32, 32), (32, 16, 16), (64, 8, 8), (256,))  # v1..v4 of one clip


@torch.no_grad()
def folded_layers(model):
    """{conv1, conv2, conv3, fc1, fc_out: (weight, bias)}: eval-mode BN folded in, plain layout."""
    p = model.eval_params()
    out = {k: (p[k][0].contiguous(), p[k][1].contiguous()) for k in ("conv1", "conv2", "conv3", "fc1")}
    out["fc_out"] = (model.fc_out.weight.detach().clone(), model.fc_out.bias.detach().clone())
    return out


class EvalStep(nn.Module):
    """One timestep of the eval-mode network: (frame, v1..v4) -> (logit, v1'..v4')."""

    def __init__(self, model):
        super().__init__()
        for name, (w, b) in folded_layers(model).items():
            self.register_buffer(f"{name}_w", w)
            self.register_buffer(f"{name}_b", b)
        self.tau, self.v_th, self.v_leak = model.lif.tau, model.lif.v_th, model.lif.v_leak
        self.pool = model.pool
        self.offset = NEUTRAL if model.pad_mode == "neutral" else 0.0

    def lif(self, v, i):
        # lif.lif_step's update, written with plain ops
        h = v + (-(v - self.v_leak) + i) / self.tau
        s = (h >= self.v_th).to(h.dtype)
        return s, h * (1 - s) + self.v_leak * s

    def forward(self, frame, v1, v2, v3, v4):
        pool = F.max_pool2d if self.pool == "max" else F.avg_pool2d
        s, vs = frame - self.offset if self.offset else frame, []
        for k, v in enumerate((v1, v2, v3)):
            name = f"conv{k + 1}"
            z = pool(F.conv2d(s, getattr(self, f"{name}_w"), getattr(self, f"{name}_b"), padding=1), 2)
            s, v = self.lif(v, z)
            vs.append(v)
        s, v = self.lif(v4, F.linear(s.flatten(1), self.fc1_w, self.fc1_b))
        vs.append(v)
        return (F.linear(s, self.fc_out_w, self.fc_out_b), *vs)


class EvalClip(nn.Module):
    """x [B, T, 1, 64, 64] -> logits [B, 2]: EvalStep unrolled over T from v = 0."""

    def __init__(self, model, T):
        super().__init__()
        self.step, self.T = EvalStep(model), int(T)

    def forward(self, x):
        c = self.step.conv1_w
        B = x.shape[0]
        vs = [torch.zeros((B, *shape), dtype=c.dtype, device=c.device) for shape in STATE_SHAPES]
        out = 0
        for t in range(self.T):
            logit, *vs = self.step(x[:, t], *vs)
            out = out + logit
        return out / self.T


def describe(model, T, fmt="onnx"):
    """What an exported file says about itself (ONNX metadata_props, NIR metadata): {key: text}."""
    frame = ("one grey DVS frame per timestep (not spikes): the 64x64 uint8 DVS-PedX frame divided by 255, "
             "float32 in 0..1")
    if model.pad_mode == "neutral":
        frame += ("; the first conv reads it minus 127/255 (pad_mode neutral), " +
                  ("inside this graph" if fmt == "onnx" else "so feed this graph frame / 255 - 127/255"))
    return {
        "pedsnn_version": __version__,
        "model": f"pedsnn convsnn (the paper's Conv-SNN; pool {model.pool}, "
                 f"conv_bias {str(getattr(model, 'conv_bias', True)).lower()}, pad_mode {model.pad_mode}), "
                 "eval mode, BN folded",
        "T": str(int(T)),
        "input": frame,
        "input_scale": "1/255",
        "class_names": json.dumps(CLASS_NAMES),
        "logit_1": "crossing: the clip's pedestrian is crossing (P(crossing) = softmax(logits)[1]); "
                   "logit 0: not crossing",
        "readout": "logits = mean over the T timesteps of the output layer",
        "reset": "membranes start at 0 at the start of every clip of T frames",
    }


def export_onnx(model, path, T, streaming=False):
    """Write the clip graph to `path`; with `streaming` also the step graph to `step_path(path)`.
    Returns the written paths."""
    clip = EvalClip(model.eval(), T).float().eval()
    x = torch.zeros(2, T, 1, 64, 64)
    meta = describe(model, T)
    _onnx_write(clip, (x,), path, ["clip"], ["logits"],
                {**meta, "graph": "clip: x [B, T, 1, 64, 64] -> logits [B, 2], T unrolled"})
    paths = [Path(path)]
    if streaming:
        vs = tuple(torch.zeros(2, *s) for s in STATE_SHAPES)
        _onnx_write(clip.step, (x[:, 0], *vs), step_path(path), ["frame", "v1", "v2", "v3", "v4"],
                    ["logit", "v1_out", "v2_out", "v3_out", "v4_out"],
                    {**meta, "graph": "step: (frame [B, 1, 64, 64], v1..v4) -> (logit [B, 2], v1'..v4'); start a "
                                      "clip with v1..v4 = 0 and average the T logits",
                     "state_shapes": json.dumps(STATE_SHAPES)})
        paths.append(step_path(path))
    return paths


def step_path(path):
    """model.onnx -> model.step.onnx"""
    path = Path(path)
    return path.with_name(f"{path.stem}.step{path.suffix or '.onnx'}")


@contextmanager
def _quiet_exporter():
    """torch.onnx's notes on a successful export (torchvision ops it skips, deprecations of its own
    internals) are not the user's business: silenced while it runs; errors still raise."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def _onnx_write(module, args, path, inputs, outputs, metadata):
    _require_onnx()
    batch = torch.export.Dim("batch")
    with atomic_path(path) as tmp, _quiet_exporter():
        prog = torch.onnx.export(module, args, input_names=inputs, output_names=outputs, dynamo=True,
                                 dynamic_shapes=tuple({0: batch} for _ in args), verbose=False)
        prog.model.metadata_props.update(metadata)
        prog.save(str(tmp))


def _require_onnx():
    for module in ("onnx", "onnxscript"):  # torch's exporter (dynamo=True) needs both
        require(module, "export", "ONNX export")


# ---------------------------------------------------------------- NIR


def to_nir(model, T, pool_as="avg"):
    """The eval-mode avg-pool network as a nir.NIRGraph (see the module docstring); `pool_as`
    "sum": SumPool2d nodes, the 1/4 of each 2x2 average folded into the conv before it."""
    nir = require("nir", "export", "NIR export")
    if pool_as not in POOL_AS:
        raise PedsnnError(f"--pool-as: must be one of {', '.join(POOL_AS)}, got {pool_as!r}")
    if model.pool != "avg":
        raise PedsnnError("NIR has no max pooling, so this max-pool model cannot be exported to NIR; "
                          "train an exportable one with --pool avg")
    p = {k: (w.cpu().numpy(), b.cpu().numpy()) for k, (w, b) in folded_layers(model.eval()).items()}
    if pool_as == "sum":  # avg_pool(conv(x, w) + b) = sum_pool(conv(x, w / 4) + b / 4), exactly
        for k in ("conv1", "conv2", "conv3"):
            p[k] = (p[k][0] / 4, p[k][1] / 4)
    Pool = nir.SumPool2d if pool_as == "sum" else nir.AvgPool2d
    dtype = p["conv1"][0].dtype

    def lif(shape):
        full = lambda v: np.full(shape, v, dtype=dtype)  # noqa: E731
        return nir.LIF(tau=full(model.lif.tau * DT), r=full(1.0), v_leak=full(model.lif.v_leak),
                       v_threshold=full(model.lif.v_th), v_reset=full(model.lif.v_leak))

    nodes, size = {"input": nir.Input(input_type={"input": np.array([1, 64, 64])})}, 64
    for k in range(3):
        w, b = p[f"conv{k + 1}"]
        nodes[f"conv{k + 1}"] = nir.Conv2d(input_shape=(size, size), weight=w, stride=1, padding=1, dilation=1,
                                           groups=1, bias=b)
        nodes[f"pool{k + 1}"] = Pool(kernel_size=np.array([2, 2]), stride=np.array([2, 2]), padding=np.array([0, 0]))
        size //= 2
        nodes[f"lif{k + 1}"] = lif((w.shape[0], size, size))
    nodes["flatten"] = nir.Flatten(input_type={"input": np.array([64, 8, 8])}, start_dim=0, end_dim=-1)
    nodes["fc1"] = nir.Affine(weight=p["fc1"][0], bias=p["fc1"][1])
    nodes["lif_fc"] = lif((256,))
    nodes["fc_out"] = nir.Affine(weight=p["fc_out"][0], bias=p["fc_out"][1])
    nodes["output"] = nir.Output(output_type={"output": np.array([2])})
    order = list(nodes)
    metadata = {**describe(model, T, "nir"), "source": f"pedsnn ConvSNN (avg pooling, BN folded; NIR {Pool.__name__})",
                "dt": DT, "T": int(T), "input_shape": "[1, 64, 64] per timestep",
                "readout": "logits = mean over the T timesteps of the output node; P(crossing) = softmax(logits)[1]",
                "pooling": "SumPool2d 2x2; the conv weights and biases before it are divided by 4 (pedsnn's average "
                           "pooling, exactly)" if pool_as == "sum" else "AvgPool2d 2x2",
                "spike_condition": "pedsnn fires on v >= v_threshold, NIR on v > v_threshold (differs only on exact ties)"}
    return nir.NIRGraph(nodes=nodes, edges=list(zip(order, order[1:])), metadata=metadata)


def export_nir(model, path, T, pool_as="avg"):
    nir = require("nir", "export", "NIR export")
    graph = to_nir(model, T, pool_as)
    with atomic_path(path) as tmp:
        nir.write(str(tmp), graph)
    return [Path(path)]


def export(model, fmt, path, T, streaming=False, pool_as="avg"):
    """Export `model` as `fmt` (onnx | nir) to `path`; returns the written paths. `pool_as`: NIR's
    pooling node (POOL_AS)."""
    if fmt == "onnx":
        _require_onnx()  # before the model is traced
        if pool_as != "avg":
            raise PedsnnError("--pool-as is for NIR; ONNX keeps the model's own pooling")
        return export_onnx(model, path, T, streaming)
    if fmt == "nir":
        require("nir", "export", "NIR export")
        if streaming:
            raise PedsnnError("--streaming is for ONNX; a NIR graph is already one timestep of the network")
        return export_nir(model, path, T, pool_as)
    raise PedsnnError(f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")
