"""Operations per layer as NeuroBench counts them, and energy ESTIMATES from them (docs/model.md#energy).

Per layer and clip (T frames), measured on test clips, for the Conv-SNN and its ReLU twin
(convann, rgbcnn) alike (NeuroBench: Yik et al., Nature Communications 2025, "Dense",
"Eff_MACs", "Eff_ACs"):

- `dense_macs`: every weight use of the layer run dense, once per frame (model/macs.py; borders
  exact: products with the zero padding are not counted).
- `effective_macs`: multiply-accumulates whose input is non-zero and not a binary spike: the
  analog frames into conv1, the ReLU outputs into the ANN's later layers (zero inputs skipped:
  44-67 % of a trained ANN's ReLU outputs are zero, so this is not its dense count).
- `effective_acs`: accumulates triggered by binary spikes: each input spike x the targets it
  reaches (the SNN's conv2, conv3, fc1, fc_out).

MACs and ACs are different operations and are never added; only their energies (pJ, one unit)
are. conv1 reads frames, not spikes, under two conventions: as given (frame / 255: a no-event
pixel is 127/255, not zero, so conv1 is in effect dense) and event-driven on the zero-centred
input (frame - 127/255: only pixels with events are non-zero; the constant part becomes a fixed
per-position bias map, free at run time; `conv1_event_driven`). A `pad_mode: neutral` model reads
the centred frame itself, so there the two conventions give one count.

Energy = effective MACs x pJ per MAC + effective ACs x pJ per AC, for three sets of constants
(CONSTANTS, all 45 nm CMOS, Horowitz, ISSCC 2014): 32-bit float, 8-bit integer weights with a
32-bit accumulator, and 32-bit float with the fetch of each operation's weight from an 8 KB SRAM.
Not counted on either side: membrane updates, BN (folded), pooling, activations, spike routing,
and (but for the third set) memory traffic. An estimate, never a measurement.

The block also reports what the zero padding of a 127/255-grey input costs (pad_mode zero): the
border ring of each map a layer reads (its rate against the inside, its share of the layer's
operations) and the operations of a clip with no events at all (`no_event_clip`).
"""

import numpy as np
import torch

from . import macs
from .convsnn import NEUTRAL  # a no-event pixel of frame / 255

LAYERS = ("conv1", "conv2", "conv3", "fc1", "fc_out")
SPIKE_SOURCES = {"conv2": "lif1", "conv3": "lif2", "fc1": "lif3", "fc_out": "lif_fc"}  # SNN: who feeds whom
ANN_SOURCES = {"conv2": "relu1", "conv3": "relu2", "fc1": "relu3", "fc_out": "relu_fc"}
MAPS = {"conv2": (16, 32, 32), "conv3": (32, 16, 16), "fc1": (64, 8, 8)}  # the map each layer reads (C, H, W)
CHUNK = 32  # clips per forward: the ANN's hooked inputs stay small

CONSTANTS = {
    "fp32": {"pj_per_mac": 4.6, "pj_per_ac": 0.9,
             "source": "Horowitz, ISSCC 2014, 45 nm: 32-bit float multiply 3.7 pJ + add 0.9 pJ = 4.6 pJ a MAC; "
                       "an AC is the add, 0.9 pJ"},
    "int8": {"pj_per_mac": 0.3, "pj_per_ac": 0.1,
             "source": "Horowitz 2014, 45 nm: 8-bit integer multiply 0.2 pJ + 32-bit integer add 0.1 pJ = 0.3 pJ a MAC "
                       "(sums of many 8-bit products need a wide accumulator); an AC is the 32-bit add, 0.1 pJ"},
    "fp32_weight_fetch": {"pj_per_mac": 9.6, "pj_per_ac": 5.9,
                          "source": "fp32 arithmetic + 5 pJ per operation to read its 32-bit weight: half of "
                                    "Horowitz's 10 pJ for a 64-bit read from an 8 KB SRAM (45 nm); no weight reuse "
                                    "assumed on either side"},
}
NOTE = ("ESTIMATE of the synaptic arithmetic per clip (T frames), counted as NeuroBench does: dense_macs (every "
        "weight use, run dense), effective_macs (non-zero, non-spike inputs), effective_acs (binary spikes x their "
        "targets); MACs and ACs are never added, only their energies; membrane updates, BN, pooling, activations "
        "and spike routing not counted, memory traffic only in fp32_weight_fetch")


def _ring(h, w):
    """Boolean [h, w]: the outermost row and column on every side."""
    m = torch.ones((h, w), dtype=torch.bool)
    m[1:-1, 1:-1] = False
    return m


class _Tally:
    """Per layer, sums over the clips fed so far: effective operations, non-zero inputs, and the
    same for the border ring of the map the layer reads."""

    def __init__(self, model):
        self.mods = {n: getattr(model, n) for n in LAYERS}
        self.grey = model.conv1.in_channels == 1
        # conv1's no-event input value: 127/255, or 0 in a model that centres its frames (pad_mode neutral)
        self.neutral = 0.0 if getattr(model, "pad_mode", "zero") == "neutral" else NEUTRAL
        keys = ("ops", "nonzero", "numel", "ring_ops", "ring_nonzero", "ring_numel")
        self.s = {n: dict.fromkeys(keys, 0.0) for n in LAYERS}
        self.conv1_event_ops = 0.0
        self.conv1_events = 0.0

    def add(self, name, x):
        x = x.detach()
        s, mod = self.s[name], self.mods[name]
        active = x != 0
        s["ops"] += macs.effective_ops(mod, active)
        s["nonzero"] += float(active.sum(dtype=torch.float64))
        s["numel"] += x.numel()
        if name in MAPS:
            c, h, w = MAPS[name]
            a = active.reshape(-1, c, h, w)  # fc1 reads the flattened (c, h, w) map
            ring = a & _ring(h, w).to(a.device)
            s["ring_ops"] += macs.effective_ops(mod, ring if name != "fc1" else ring.reshape(len(a), -1))
            s["ring_nonzero"] += float(ring.sum(dtype=torch.float64))
            s["ring_numel"] += len(a) * c * (2 * h + 2 * w - 4)
        if name == "conv1" and self.grey:  # event-driven convention: the zero-centred frame
            events = x != torch.as_tensor(self.neutral, dtype=x.dtype, device=x.device)
            self.conv1_event_ops += macs.effective_ops(mod, events)
            self.conv1_events += float(events.sum(dtype=torch.float64))


def _is_snn(model):
    return hasattr(model, "spike_rates")


@torch.no_grad()
def tally(model, x):
    """_Tally of `model` (eval mode, BN running statistics untouched) on clips x [B, T, C, 64, 64]:
    the SNN's layers from its recorded spikes, the ANN's from forward pre-hooks on its layers."""
    was_training = model.training
    model.eval()
    t = _Tally(model)
    try:
        if _is_snn(model):
            for chunk in x.split(CHUNK):
                spikes = {}
                model.forward_fast(chunk, spikes=spikes, update_stats=False)
                t.add("conv1", model.centre(chunk).reshape(-1, *chunk.shape[2:]))  # what conv1 reads
                for name, src in SPIKE_SOURCES.items():
                    for s in spikes[src]:
                        t.add(name, s)
        else:
            hooks = [t.mods[n].register_forward_pre_hook(lambda mod, inp, n=n: t.add(n, inp[0])) for n in LAYERS]
            try:
                for chunk in x.split(CHUNK):
                    model(chunk)
            finally:
                for h in hooks:
                    h.remove()
    finally:
        model.train(was_training)
    return t


def _layers(model, t, n_clips, T):
    dense = macs.dense_macs_per_layer(model, (T, model.conv1.in_channels, 64, 64))
    snn = _is_snn(model)
    sources = SPIKE_SOURCES if snn else ANN_SOURCES
    out = {}
    for n in LAYERS:
        s = t.s[n]
        ac = snn and n != "conv1"
        eff = s["ops"] / n_clips
        out[n] = {"input": "frames" if n == "conv1" else ("spikes of " if ac else "ReLU outputs of ") + sources[n],
                  "dense_macs": dense[n], "effective_macs": 0.0 if ac else eff, "effective_acs": eff if ac else 0.0,
                  "input_nonzero": s["nonzero"] / s["numel"] if s["numel"] else None}
    return out


def _totals(layers):
    return {k: sum(r[k] for r in layers.values()) for k in ("dense_macs", "effective_macs", "effective_acs")}


def _energies(totals, conv1_macs=None, conv1_event_macs=None):
    out = {}
    for name, c in CONSTANTS.items():
        eff = totals["effective_macs"] * c["pj_per_mac"] + totals["effective_acs"] * c["pj_per_ac"]
        dense = totals["dense_macs"] * c["pj_per_mac"]
        row = {**c, "dense_uj": dense * 1e-6, "effective_uj": eff * 1e-6,
               "dense_over_effective": dense / eff if eff else None}
        if conv1_event_macs is not None:
            ev = eff + (conv1_event_macs - conv1_macs) * c["pj_per_mac"]
            row.update(effective_uj_conv1_event_driven=ev * 1e-6,
                       dense_over_effective_conv1_event_driven=dense / ev if ev else None)
        out[name] = row
    return out


def block(model, x):
    """The metrics.json `energy` block of `model` on clips x [B, T, C, 64, 64] (see the module docstring)."""
    n, T = x.shape[:2]
    t = tally(model, x)
    layers = _layers(model, t, n, T)
    totals = _totals(layers)
    doc = {"estimate": True, "note": NOTE, "model": "convsnn" if _is_snn(model) else type(model).__name__.lower(),
           "pad_mode": getattr(model, "pad_mode", "zero"),
           "n_clips": int(n), "T": int(T), "layers": layers, "totals": totals}
    event = None
    if t.grey:
        event = t.conv1_event_ops / n
        doc["conv1_event_driven"] = {
            "effective_macs": event, "input_nonzero": t.conv1_events / t.s["conv1"]["numel"],
            "note": "conv1 on frame - 127/255: only pixels with events are non-zero (the constant part is a fixed "
                    "per-position bias map; at the border it differs from the inside because of the zero padding)"}
    doc["energy"] = _energies(totals, layers["conv1"]["effective_macs"], event)
    doc["border"] = {}
    for n in MAPS:
        s = t.s[n]
        doc["border"][n] = {"reads": layers[n]["input"], "ring_rate": s["ring_nonzero"] / s["ring_numel"],
                            "inner_rate": (s["nonzero"] - s["ring_nonzero"]) / (s["numel"] - s["ring_numel"]),
                            "ring_share_of_ops": s["ring_ops"] / s["ops"] if s["ops"] else None}
    if t.grey:
        doc["no_event_clip"] = no_event_clip(model, T, totals)
    return doc


def no_event_clip(model, T, test_totals=None):
    """Operations of one clip of T frames without a single event (every pixel 127/255), and their
    share of the test clips' mean (`test_totals`)."""
    param = next(model.parameters())
    x = torch.full((1, T, 1, 64, 64), NEUTRAL, dtype=param.dtype, device=param.device)
    t = tally(model, x)
    layers = _layers(model, t, 1, T)
    tot = _totals(layers)
    out = {"effective_macs": tot["effective_macs"], "effective_acs": tot["effective_acs"],
           "per_layer": {n: {k: layers[n][k] for k in ("effective_macs", "effective_acs")} for n in LAYERS},
           "energy_uj": {k: v["effective_uj"] for k, v in _energies(tot).items()}}
    if test_totals:
        for k in ("effective_macs", "effective_acs"):
            out[f"{k}_share_of_test"] = tot[k] / test_totals[k] if test_totals[k] else None
    return out


def estimate(model, x):
    """Energy block of `model` on clips x [B, T, C, 64, 64] (eval mode, BN statistics untouched)."""
    return block(model, x)


def estimate_on_test(model, test_sets, cfg, n_clips=64):
    """Energy block on up to `n_clips` test clips per domain (seeded pick, as the spike rates);
    None for a model without the paper's conv / linear layers (events-logreg)."""
    if not all(isinstance(getattr(model, n, None), torch.nn.Module) for n in LAYERS):
        return None
    xs = []
    for ds in test_sets.values():
        if ds is None or len(ds) == 0:
            continue
        idx = np.random.default_rng(cfg.seed).choice(len(ds), min(n_clips, len(ds)), replace=False)
        xs += [torch.as_tensor(ds[int(i)][0]) for i in idx]
    if not xs:
        return None
    return block(model, torch.stack(xs).to(torch.device(cfg.device)))


def compare(snn, ann):
    """Energy of an ANN block over an SNN block's, per set of constants: the ANN's effective
    (zero-skipping) energy against the SNN's, with conv1 dense on both sides and, for the SNN, also
    event-driven. Per clip, each on its own test clips."""
    out = {}
    for k in CONSTANTS:
        a, s = ann["energy"][k], snn["energy"][k]
        out[k] = {"ann_effective_uj": a["effective_uj"], "snn_effective_uj": s["effective_uj"],
                  "ann_over_snn": a["effective_uj"] / s["effective_uj"] if s["effective_uj"] else None,
                  "ann_dense_over_snn": a["dense_uj"] / s["effective_uj"] if s["effective_uj"] else None}
        ev = s.get("effective_uj_conv1_event_driven")
        if ev:
            out[k]["ann_over_snn_conv1_event_driven"] = a["effective_uj"] / ev
    return out


def block_md(e):
    """The run report's section for an energy block: counts per layer, energies, the padding cost."""
    big = lambda v: f"{v:,.0f}"  # noqa: E731
    rows = ["| layer | input | non-zero inputs | dense MACs | effective MACs | effective ACs |",
            "|---|---|---:|---:|---:|---:|"]
    for name, r in e["layers"].items():
        nz = "–" if r["input_nonzero"] is None else f"{r['input_nonzero']:.3f}"
        rows.append(f"| {name} | {r['input']} | {nz} | {big(r['dense_macs'])} | {big(r['effective_macs'])} | "
                    f"{big(r['effective_acs'])} |")
    t = e["totals"]
    rows.append(f"| all layers | | | {big(t['dense_macs'])} | {big(t['effective_macs'])} | {big(t['effective_acs'])} |")
    ev = e.get("conv1_event_driven")
    rows += ["", "| constants | pJ / MAC | pJ / AC | dense µJ | effective µJ | dense / effective |"
             + (" effective µJ, conv1 event-driven |" if ev else ""),
             "|---|---:|---:|---:|---:|---:|" + ("---:|" if ev else "")]
    for k, v in e["energy"].items():
        ratio = f"{v['dense_over_effective']:.2f}x" if v["dense_over_effective"] else "–"
        rows.append(f"| {k} | {v['pj_per_mac']} | {v['pj_per_ac']} | {v['dense_uj']:.2f} | {v['effective_uj']:.2f} | "
                    f"{ratio} |" + (f" {v['effective_uj_conv1_event_driven']:.2f} |" if ev else ""))
    lines = rows + ["", f"Estimate, not a measurement: {e['n_clips']} test clips of T = {e['T']}; MACs and ACs are never "
                        "added, only their energies. Constants: " + "; ".join(
                            f"{k}: {v['source']}" for k, v in e["energy"].items()) + "."]
    if ev:
        lines += ["", f"conv1 event-driven (on frame − 127/255): {big(ev['effective_macs'])} MACs per clip "
                      f"({ev['input_nonzero']:.3f} of the pixels carry events) instead of "
                      f"{big(e['layers']['conv1']['effective_macs'])}."]
    b = e.get("border") or {}
    if b:
        lines += ["", "Border ring (outermost row and column of each map; pad_mode "
                      f"{e.get('pad_mode', 'zero')}): " + "; ".join(f"{r['reads']}: {r['ring_rate']:.3f} on the ring, {r['inner_rate']:.3f} "
                                             f"inside, {100 * (r['ring_share_of_ops'] or 0):.0f} % of {n}'s operations"
                                             for n, r in b.items()) + "."]
    ne = e.get("no_event_clip")
    if ne:
        share = ne.get("effective_acs_share_of_test")
        lines += ["", f"A clip with no events costs {big(ne['effective_acs'])} effective ACs and "
                      f"{big(ne['effective_macs'])} effective MACs"
                  + (f" ({100 * share:.0f} % of a test clip's ACs)" if share is not None else "") + "."]
    return "\n".join(lines)
