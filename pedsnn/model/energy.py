"""Synaptic operations actually triggered by spikes, and an energy estimate (docs/model.md).

Per layer and clip (T timesteps), against the same network run as an ANN (dense, every input
multiplied by every weight it meets, once per frame):

- conv2, conv3 (fed by spikes): each input spike is one accumulate (AC) per target it reaches:
  C_out x the output positions whose 3x3 window holds it (9 inside the map, fewer at the border;
  counted exactly by convolving the spike map with a ones kernel).
- fc1, fc_out (fed by spikes): each input spike reaches out_features targets.
- conv1 gets the analog frames (frame / 255), not spikes: it stays a multiply-accumulate (MAC)
  layer in the SNN too, counted dense like the ANN's.
- the ANN's dense MACs use the same border-exact count (products with the zero padding are not
  counted), so the SNN/ANN ratio of a spike-fed layer is its inputs' mean spike rate.

Energy: 0.9 pJ per AC and 4.6 pJ per MAC (32-bit float, 45 nm CMOS, Horowitz, ISSCC 2014). This is
an estimate of the synaptic arithmetic only: membrane updates, pooling, BN (folded into the weights)
and memory traffic are not counted on either side, and real hardware differs.
"""

import numpy as np
import torch
import torch.nn.functional as F

from .convsnn import ConvSNN

E_AC_PJ = 0.9
E_MAC_PJ = 4.6
SOURCE = "Horowitz, ISSCC 2014: 45 nm, 32-bit float add 0.9 pJ, multiply-accumulate 4.6 pJ"
# (layer, the recorded spikes feeding it or None for the frames, input shape, out channels / features)
LAYERS = (("conv1", None, (1, 64, 64), 16), ("conv2", "lif1", (16, 32, 32), 32), ("conv3", "lif2", (32, 16, 16), 64),
          ("fc1", "lif3", (64, 8, 8), 256), ("fc_out", "lif_fc", (256,), 2))
CONVS = ("conv1", "conv2", "conv3")


def _targets(active, c_out):
    """Synaptic targets reached by the active inputs of a 3x3, padding-1 conv: active [N, C, H, W]
    (1 = active) -> c_out x sum over inputs of the output positions whose window holds them."""
    per_position = active.sum(1, keepdim=True, dtype=torch.float64)
    ones = torch.ones((1, 1, 3, 3), dtype=torch.float64)
    return c_out * float(F.conv2d(per_position, ones, padding=1).sum())


def dense_macs(name, layer_in, c_out):
    """MACs of one frame through layer `name` run dense (border-exact for the 3x3 convs)."""
    if name not in CONVS:
        return int(np.prod(layer_in)) * c_out
    return _targets(torch.ones((1, *layer_in)), c_out)


def count_operations(spikes, n_clips, T):
    """Per layer, per clip: {op, snn_ops, ann_macs, input_rate} from recorded spikes
    {lif1, lif2, lif3, lif_fc: [tensors [b, ...] of one timestep each]} of n_clips clips of T frames."""
    out = {}
    for name, source, shape, c_out in LAYERS:
        ann = dense_macs(name, shape, c_out) * T
        if source is None:  # the analog frames: MACs in the SNN too
            out[name] = {"op": "MAC", "snn_ops": ann, "ann_macs": ann, "input_rate": None}
            continue
        ss = spikes[source]
        n_spikes = sum(float(s.sum()) for s in ss)
        ops = (n_spikes * c_out if name not in CONVS else
               sum(_targets(s.reshape(-1, *shape).double(), c_out) for s in ss))
        out[name] = {"op": "AC", "snn_ops": ops / n_clips, "ann_macs": ann,
                     "input_rate": n_spikes / (n_clips * T * int(np.prod(shape)))}
    return out


def energy_block(layers, n_clips, T):
    """The metrics.json block: per layer counts and energies, totals, and what they are."""
    rows = {}
    for name, r in layers.items():
        e = E_MAC_PJ if r["op"] == "MAC" else E_AC_PJ
        rows[name] = {**r, "snn_pj": r["snn_ops"] * e, "ann_pj": r["ann_macs"] * E_MAC_PJ}
    snn = sum(r["snn_pj"] for r in rows.values())
    ann = sum(r["ann_pj"] for r in rows.values())
    return {"estimate": True,
            "note": "energy ESTIMATE of the synaptic arithmetic per clip (T frames): SNN = spike-triggered "
                    "accumulates (conv1: MACs on the analog frames), ANN = the same network run dense; "
                    "membrane updates, pooling and memory traffic not counted",
            "source": SOURCE, "pj_per_ac": E_AC_PJ, "pj_per_mac": E_MAC_PJ, "n_clips": n_clips, "T": T,
            "layers": rows, "snn_synops": sum(r["snn_ops"] for r in rows.values() if r["op"] == "AC"),
            "snn_macs": sum(r["snn_ops"] for r in rows.values() if r["op"] == "MAC"),
            "ann_macs": sum(r["ann_macs"] for r in rows.values()),
            "snn_uj": snn * 1e-6, "ann_uj": ann * 1e-6, "ann_over_snn": ann / snn if snn else None}


@torch.no_grad()
def estimate(model, x):
    """Energy block of `model` (eval mode, BN running statistics untouched) on clips x [B, T, 1, 64, 64]."""
    model.eval()
    spikes = {}
    model.forward_fast(x, spikes=spikes, update_stats=False)
    return energy_block(count_operations(spikes, x.shape[0], x.shape[1]), x.shape[0], x.shape[1])


def estimate_on_test(model, test_sets, cfg, n_clips=64):
    """Energy block on up to `n_clips` test clips per domain (seeded pick, as the spike rates);
    None for a model that is not the Conv-SNN (no spikes to count)."""
    if not isinstance(model, ConvSNN):
        return None
    xs = []
    for ds in test_sets.values():
        if ds is None or len(ds) == 0:
            continue
        idx = np.random.default_rng(cfg.seed).choice(len(ds), min(n_clips, len(ds)), replace=False)
        xs += [torch.as_tensor(ds[int(i)][0]) for i in idx]
    if not xs:
        return None
    return estimate(model, torch.stack(xs).to(torch.device(cfg.device)))
