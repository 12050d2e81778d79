"""Baselines beside the Conv-SNN on the same clips (docs/benchmarks.md): `run(cfg, out)` trains
each model of a list for each seed through `pedsnn.train.train` (same splits, protocol,
oversampling, augmentation and metrics; only `model`, `input` and `seed` change) and collects
their test metrics, parameter counts and dense MACs per clip into `out/baselines.json`.

Run folders are `out/<model>/seed<k>/`; a finished one (metrics.json present) is read, not
retrained, and a killed one resumes, so `run` can be called again after an interruption.
"""

import math
from pathlib import Path

import numpy as np

from . import config as config_mod
from .config import MODEL_INPUTS
from .model.macs import dense_macs_per_clip
from .model.registry import build_model, input_shape
from .runs import RunDir, read_history, read_json, write_json
from .train import train

MODELS = tuple(MODEL_INPUTS)  # convsnn, convann, rgbcnn, events-logreg
SEEDS = (0, 1, 2)
METRICS = ("accuracy", "f1", "balanced_accuracy", "roc_auc")


def model_config(cfg, model, seed):
    """`cfg` for one baseline run: the model, the input it reads, the seed."""
    return config_mod.from_dict({"model": model, "input": MODEL_INPUTS[model], "seed": int(seed)}, base=cfg)


def cost(cfg):
    """{params, dense_macs_per_clip} of cfg's model. events-logreg: its weights and one MAC per
    feature (the thresholding and counting of 2 T + 8 statistics is not counted)."""
    model = build_model(cfg)
    if cfg.model == "events-logreg":
        n = int(model.coef.numel())
        return {"params": n + 1, "dense_macs_per_clip": n}
    return {"params": sum(p.numel() for p in model.parameters() if p.requires_grad),
            "dense_macs_per_clip": dense_macs_per_clip(model, input_shape(cfg))}


def run(cfg, out_dir, models=MODELS, seeds=SEEDS, progress=False, log=print):
    """Train (or read) every model x seed under out_dir; returns and writes the baselines document."""
    out_dir = Path(out_dir)
    rows = []
    for model in models:
        for seed in seeds:
            c = model_config(cfg, model, seed)
            run = RunDir(out_dir / model / f"seed{seed}")
            doc = read_json(run.metrics)
            if doc is None:
                log(f"--- {model} seed {seed} -> {run.root}")
                doc = train(c, run.root, resume=run.last.exists(), progress=progress, log=log)
            seconds = sum(h["seconds"] for h in read_history(run.history))
            rows.append({"model": model, "seed": int(seed), "run_dir": str(run.root), "best_epoch": doc["best_epoch"],
                         "train_seconds": round(seconds, 1), **cost(c),
                         "splits": {s: {k: m.get(k) for k in ("n", *METRICS)} for s, m in doc["splits"].items()}})
    result = {"protocol": cfg.protocol, "models": list(models), "seeds": [int(s) for s in seeds],
              "runs": rows, "summary": summarise(rows)}
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "baselines.json", result)
    return result


def mean_sd_ci(values, level=0.95, bounds=(-1.0, 1.0)):
    """(mean, sd, [lo, hi]) of values with a Student-t interval clipped to `bounds` (metrics lie in
    0..1, their differences in -1..1); None entries are left out."""
    from scipy import stats

    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if len(v) == 0:
        return None, None, None
    m = float(v.mean())
    if len(v) == 1:
        return m, None, None
    sd = float(v.std(ddof=1))
    h = float(stats.t.ppf((1 + level) / 2, len(v) - 1)) * sd / math.sqrt(len(v))
    return m, sd, [max(bounds[0], m - h), min(bounds[1], m + h)]


def summarise(rows, split="combined", reference="convsnn"):
    """Per model: mean, sd and t-CI over seeds of each metric on `split`, and the paired difference
    to `reference` (same seed) where both ran."""
    out = {}
    ref = {r["seed"]: r for r in rows if r["model"] == reference}
    for model in dict.fromkeys(r["model"] for r in rows):
        mine = [r for r in rows if r["model"] == model]
        s = {"n_seeds": len(mine), "params": mine[0]["params"], "dense_macs_per_clip": mine[0]["dense_macs_per_clip"],
             "train_seconds_mean": float(np.mean([r["train_seconds"] for r in mine]))}
        for k in METRICS:
            m, sd, ci = mean_sd_ci([r["splits"][split][k] for r in mine], bounds=(0.0, 1.0))
            s[k] = {"mean": m, "sd": sd, "ci95": ci}
            if model != reference and ref:
                d = [r["splits"][split][k] - ref[r["seed"]]["splits"][split][k] for r in mine
                     if r["seed"] in ref and r["splits"][split][k] is not None
                     and ref[r["seed"]]["splits"][split][k] is not None]
                m, sd, ci = mean_sd_ci(d)
                s[k]["minus_" + reference] = {"mean": m, "sd": sd, "ci95": ci, "n_pairs": len(d)}
        out[model] = s
    return out


def table_md(summary, reference="convsnn"):
    """Markdown table: mean ± sd [95% CI] of accuracy, F1, ROC-AUC per model, with the paired
    accuracy difference to the reference and the dense MACs per clip."""
    def f(x):
        if x["mean"] is None:
            return "–"
        t = f"{x['mean']:.3f}" + (f" ± {x['sd']:.3f}" if x["sd"] is not None else "")
        return t + (f" [{x['ci95'][0]:.3f}, {x['ci95'][1]:.3f}]" if x["ci95"] else "")

    rows = [f"| model | seeds | accuracy | F1 | ROC-AUC | accuracy − {reference} (paired) | params | dense MACs / clip |",
            "|---|---:|---|---|---|---|---:|---:|"]
    for model, s in summary.items():
        diff = s["accuracy"].get("minus_" + reference)
        rows.append(f"| {model} | {s['n_seeds']} | {f(s['accuracy'])} | {f(s['f1'])} | {f(s['roc_auc'])} | "
                    f"{f(diff) if diff else '–'} | {s['params']:,} | {s['dense_macs_per_clip']:,} |")
    return "\n".join(rows)
