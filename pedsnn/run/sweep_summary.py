"""A sweep's summary.json (pedsnn.run.sweep): per condition and test split the metrics over seeds
(descriptive), the primary endpoint (combined balanced accuracy against the baseline, pedsnn.run.stats),
operations per clip, the probes across seeds and the data's box ceilings."""

import json
import math
from pathlib import Path

import numpy as np
from scipy.stats import t as t_dist
from scipy.stats import ttest_rel

from .. import config as config_mod
from ..config import TEST_SPLITS
from ..data.datasets import plan
from ..errors import PedsnnError
from ..infra.atomic import atomic_path
from ..model.energy import CONSTANTS
from . import predictions, probe, stats
from .rundir import SweepDir, read_json
from .sweep import METRICS, trial_config, trial_dir


def _num(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def describe(values):
    """n, mean, sd (ddof 1) and the 95 % t-interval of the mean of `values`."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    out = {"n": n, "mean": _num(x.mean()) if n else None, "sd": None, "ci95": None}
    if n >= 2:
        sd = float(x.std(ddof=1))
        half = float(t_dist.ppf(0.975, n - 1)) * sd / math.sqrt(n)
        out.update(sd=sd, ci95=[float(x.mean()) - half, float(x.mean()) + half])
    return out


def paired(values, base_values):
    """The paired difference values - base_values (same seeds): describe() plus a paired t-test p."""
    out = describe(np.subtract(values, base_values)) if values else describe([])
    out["p"] = None
    if len(values) >= 2 and out["sd"]:
        out["p"] = _num(ttest_rel(values, base_values).pvalue)
    elif len(values) >= 2:
        out["p"] = 1.0 if out["mean"] == 0 else 0.0  # identical differences: no variance to test against
    return out


def _metric_values(out_dir, cond, seeds, ok):
    """{(split, metric): {seed: value}} of the finished trials of `cond`."""
    vals = {}
    for s in seeds:
        if not ok(cond, s):
            continue
        doc = json.loads(SweepDir(out_dir).trial(cond, s).metrics.read_text())
        for split in TEST_SPLITS:
            m = doc["splits"].get(split) or {"absent": True}
            for metric in METRICS:
                v = None if m.get("absent") else _num(m.get(metric))
                if v is not None:
                    vals.setdefault((split, metric), {})[s] = v
    return vals


# ---------------------------------------------------------------- operations per clip

OPS_NOTE = ("operations per clip as NeuroBench counts them, MACs and ACs never added: dense MACs (every conv / "
            "linear weight use of one clip); effective MACs (those with a non-zero, non-spike input: conv1 on the "
            "frames, the ANN's layers on their ReLU outputs) and effective ACs (spikes x their targets), measured on "
            "the test clips (the `energy` block of the trial's metrics.json, pedsnn/model/energy.py); energy: the "
            "fp32 estimate of the effective operations (4.6 pJ a MAC, 0.9 pJ an AC, 45 nm), the only sum of the two")


def model_cost(cfg):
    """{params, macs_per_layer, macs_per_clip} of cfg's model. The logistic regressions (events-logreg,
    events-map-logreg): their weights and one MAC per feature (computing the event statistics is
    not counted)."""
    from ..model.logreg import FIT_MODELS
    from ..model.macs import dense_macs_per_layer
    from ..model.registry import build_model, input_shape

    model = build_model(config_mod.from_dict({"backend": "torch"}, base=cfg))  # counting needs no C++ build
    if cfg.model in FIT_MODELS:
        n = int(model.coef.numel())
        return {"params": n + 1, "macs_per_layer": {"linear": n}, "macs_per_clip": n}
    layers = dense_macs_per_layer(model, input_shape(cfg))
    return {"params": sum(p.numel() for p in model.parameters() if p.requires_grad), "macs_per_layer": layers,
            "macs_per_clip": sum(layers.values())}


def condition_operations(out_dir, sweep, cond, done_seeds):
    """Operations per clip of one condition (OPS_NOTE); None for an invalid config."""
    try:
        cfg = trial_config(sweep, cond, sweep["seeds"][0], 1)
    except PedsnnError:
        return None
    cost = model_cost(cfg)
    out = {"model": cfg.model, "input": cfg.input, **cost, "effective_macs_per_clip": None,
           "effective_acs_per_clip": None, "effective_acs_by_seed": None}
    energy = {s: (read_json(SweepDir(out_dir).trial(cond, s).metrics) or {}).get("energy") for s in done_seeds}
    energy = {s: e for s, e in energy.items() if e}
    if energy:  # measured on the trial's test clips
        out.update(effective_macs_per_clip=describe([e["totals"]["effective_macs"] for e in energy.values()]),
                   effective_acs_per_clip=describe([e["totals"]["effective_acs"] for e in energy.values()]),
                   effective_acs_by_seed={s: e["totals"]["effective_acs"] for s, e in energy.items()})
        # what the padding costs: a clip without a single event, and the border ring of conv2's input
        # (lif1's spikes; relu1's outputs in the ANN) against its inside
        if all("no_event_clip" in e for e in energy.values()):
            out.update(no_event_acs_per_clip=describe([e["no_event_clip"]["effective_acs"] for e in energy.values()]),
                       no_event_macs_per_clip=describe([e["no_event_clip"]["effective_macs"] for e in energy.values()]),
                       lif1_ring_rate=describe([e["border"]["conv2"]["ring_rate"] for e in energy.values()]),
                       lif1_inner_rate=describe([e["border"]["conv2"]["inner_rate"] for e in energy.values()]))
        uj = [e["energy"]["fp32"]["effective_uj"] for e in energy.values()]
    else:  # no block (events-logreg): its dense count is all it computes
        uj = [cost["macs_per_clip"] * CONSTANTS["fp32"]["pj_per_mac"] * 1e-6] * len(done_seeds)
    out["energy_uj_per_clip"] = describe(uj)
    return out


def primary_endpoint(out_dir, sweep, ok):
    """The sweep's one primary endpoint (docs/statistics.md): combined balanced accuracy of every
    condition against the baseline from the trials' test_predictions.csv, paired on the test clips
    where they are the same (else unpaired, and said so), by a bootstrap of seeds then test
    sequences; p-values and TOST (margin stats.MARGIN) Holm-adjusted across the conditions, each
    worded better / worse / equivalent / inconclusive; beside them each condition's own level
    (`levels`: mean over seeds with the hierarchical interval)."""
    tables = {c: {s: predictions.read(SweepDir(out_dir).trial(c, s).test_predictions)
                  for s in sweep["seeds"] if ok(c, s) and SweepDir(out_dir).trial(c, s).test_predictions.is_file()}
              for c in sweep["conditions"]}
    if not tables[sweep["baseline"]]:
        return {"note": "the baseline has no finished trial with test predictions: no comparison"}
    return {"metric": stats.PRIMARY, "split": "combined", "margin": stats.MARGIN, "alpha": stats.ALPHA,
            "adjustment": "Holm across the conditions (p and the TOST p separately)",
            "comparisons": stats.compare_conditions(tables, sweep["baseline"]),
            # each condition's own value: the mean over seeds, the same bootstrap's interval (descriptive)
            "levels": {c: stats.hierarchical_bootstrap(t) for c, t in tables.items() if t}}


def probes_across_seeds(out_dir, sweep, ok):
    """{condition: probe.compare_probes} for each condition with 2+ finished trials that saved
    their probe predictions: every probe against `ordered`, across the seeds."""
    out = {}
    for c in sweep["conditions"]:
        runs = {s: probe.read_predictions(SweepDir(out_dir).trial(c, s)) for s in sweep["seeds"] if ok(c, s)}
        runs = {s: t for s, t in runs.items() if t is not None}
        if len(runs) >= 2:
            out[c] = probe.compare_probes(runs)
    return out


def data_ceilings(sweep):
    """The box ceilings (probe.ceilings) of the baseline's data (or the first valid condition's), None
    without boxes or readable data: they
    describe the task (all clips, grouped CV), the same for every trial."""
    for c in dict.fromkeys([sweep["baseline"], *sweep["conditions"]]):
        try:
            cfg = trial_config(sweep, c, sweep["seeds"][0], 1)
            sources, table, _, _ = plan(cfg)
        except PedsnnError:  # an invalid condition or unreadable data: its trials' errors say so
            continue
        return probe.ceilings(table, sources, cfg.T, seed=cfg.seed)
    return None


def summarize(out_dir, sweep, failed, seconds):
    """DIR/summary.json: trials (status, error, seconds), per-condition stats, paired differences."""
    out_dir = Path(out_dir)
    seeds, base = sweep["seeds"], sweep["baseline"]

    def ok(c, s):
        return (c, s) not in failed and SweepDir(out_dir).trial(c, s).metrics.is_file()

    trials = []
    for c in sweep["conditions"]:
        for s in seeds:
            t = {"condition": c, "seed": s, "run_dir": str(trial_dir(out_dir, c, s).relative_to(out_dir))}
            if (c, s) in failed:
                t.update(status="failed", **failed[(c, s)])
            elif ok(c, s):
                t.update(status="done", seconds=seconds.get((c, s)))
            else:
                t.update(status="missing")
            trials.append(t)
    values = {c: _metric_values(out_dir, c, seeds, ok) for c in sweep["conditions"]}
    conditions, differences = {}, {}
    for c in sweep["conditions"]:
        conditions[c] = {split: {metric: describe(list(values[c].get((split, metric), {}).values()))
                                 for metric in METRICS} for split in TEST_SPLITS}
        if c == base:
            continue
        differences[c] = {}
        for split in TEST_SPLITS:
            differences[c][split] = {}
            for metric in METRICS:
                a, b = values[c].get((split, metric), {}), values[base].get((split, metric), {})
                common = [s for s in seeds if s in a and s in b]
                differences[c][split][metric] = {**paired([a[s] for s in common], [b[s] for s in common]),
                                                 "seeds": common}
    operations = {}
    for c in sweep["conditions"]:
        op = condition_operations(out_dir, sweep, c, [s for s in seeds if ok(c, s)])
        if op is not None:  # beside the accuracy it buys: combined test split
            operations[c] = {**op, "accuracy": conditions[c]["combined"]["accuracy"]}
    doc = {"baseline": base, "seeds": seeds, "metrics": list(METRICS), "splits": list(TEST_SPLITS),
           "primary": primary_endpoint(out_dir, sweep, ok),
           "interval": "descriptive: 95 % t-interval of the mean over seeds (n - 1 degrees of freedom)",
           "test": "descriptive: paired t-test over seeds (same seed, same split), two-sided, uncorrected",
           "n_trials": len(trials), "n_done": sum(t["status"] == "done" for t in trials),
           "n_failed": sum(t["status"] == "failed" for t in trials),
           "trials": trials, "conditions": conditions, "differences": differences,
           "operations_note": OPS_NOTE, "operations": operations,
           "probes": probes_across_seeds(out_dir, sweep, ok), "ceilings": data_ceilings(sweep)}
    with atomic_path(SweepDir(out_dir).summary) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=1))
    return doc
