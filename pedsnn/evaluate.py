"""Test metrics per split (docs/data.md#metrics) and `pedsnn evaluate CHECKPOINT`.

The best checkpoint is evaluated without class weights: the class weights only shape the training
loss; predictions are argmax(logits) and scores are softmax probabilities of the crossing class.

metrics.json (issue 2), one entry per test split `jaad`, `carla_normal`, `carla_adverse`, `combined`:
    n (clips), n_sequences, accuracy, f1, precision, recall (crossing class = 1), balanced_accuracy, roc_auc, pr_auc,
    majority_baseline, confusion [[tn, fp], [fn, tp]], ci95 {accuracy: [lo, hi], f1: [lo, hi]}
plus `absent` (bool) and `notes` ({metric: why it is null or a fallback}).

Documented fallbacks (never a crash):
- a split with no clips (domain not given, or every sequence shorter than T) is `absent: true`
  with every metric null;
- a single-class split has roc_auc and pr_auc null (undefined with one class); precision, recall
  and F1 follow scikit-learn's `zero_division=0` convention, and balanced accuracy is the recall of
  the one class present;
- `majority_baseline` is the accuracy of always predicting the split's own majority class (the best
  any constant predictor can do on that split);
- ci95 resamples whole sequences with replacement (clips of one sequence are strongly correlated),
  `cfg.bootstrap` times, seeded with `cfg.seed`; with a single sequence the interval collapses to the
  point estimate (noted).
"""

import json
import warnings
from pathlib import Path

import numpy as np
import torch
from sklearn import metrics as skm

from .config import DOMAINS
from .errors import PedsnnError

SPLITS = (*DOMAINS, "combined")
METRIC_KEYS = ("accuracy", "f1", "precision", "recall", "balanced_accuracy", "roc_auc", "pr_auc",
               "majority_baseline")


# ---------------------------------------------------------------- metrics on arrays

def bootstrap_ci(y_true, y_pred, groups, n_boot=1000, seed=42, level=0.95):
    """Percentile CI of accuracy and F1, resampling groups (sequences), not clips.

    Each resample draws as many groups as there are, with replacement, and pools their clips.
    Works on per-group confusion counts, so 1000 resamples cost microseconds.
    """
    y_true, y_pred = np.asarray(y_true), np.asarray(y_pred)
    _, g = np.unique(np.asarray(groups), return_inverse=True)
    n_groups = g.max() + 1
    counts = np.zeros((n_groups, 4))  # tn, fp, fn, tp per group
    np.add.at(counts, (g, 2 * y_true + y_pred), 1)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_groups, size=(n_boot, n_groups))
    mult = np.stack([np.bincount(d, minlength=n_groups) for d in draws])  # [n_boot, n_groups]
    tn, fp, fn, tp = (mult @ counts).T
    acc = (tp + tn) / (tn + fp + fn + tp)
    denom = 2 * tp + fp + fn
    f1 = np.divide(2 * tp, denom, out=np.zeros_like(denom), where=denom > 0)
    q = [100 * (1 - level) / 2, 100 * (1 + level) / 2]
    return {"accuracy": [float(v) for v in np.percentile(acc, q)],
            "f1": [float(v) for v in np.percentile(f1, q)]}


def split_metrics(y_true, scores, groups, n_boot=1000, seed=42):
    """All metrics of one test split. `scores` = P(crossing); prediction = scores > 0.5."""
    y_true = np.asarray(y_true).astype(np.int64)
    scores = np.asarray(scores, dtype=np.float64)
    if len(y_true) == 0:
        return absent_split("no test clips")
    y_pred = (scores > 0.5).astype(np.int64)
    notes = {}
    classes = np.unique(y_true)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # single-class splits: sklearn warns, we note it instead
        out = {
            "n": int(len(y_true)),
            "n_sequences": int(len(set(groups))),
            "absent": False,
            "accuracy": float(skm.accuracy_score(y_true, y_pred)),
            "f1": float(skm.f1_score(y_true, y_pred, pos_label=1, zero_division=0)),
            "precision": float(skm.precision_score(y_true, y_pred, pos_label=1, zero_division=0)),
            "recall": float(skm.recall_score(y_true, y_pred, pos_label=1, zero_division=0)),
            "balanced_accuracy": float(skm.balanced_accuracy_score(y_true, y_pred)),
        }
    if len(classes) < 2:
        which = "crossing" if classes[0] == 1 else "non-crossing"
        reason = f"single-class split (only {which} clips): undefined"
        out["roc_auc"] = out["pr_auc"] = None
        notes["roc_auc"] = notes["pr_auc"] = reason
        notes["balanced_accuracy"] = "single-class split: recall of the one class present"
    else:
        out["roc_auc"] = float(skm.roc_auc_score(y_true, scores))
        out["pr_auc"] = float(skm.average_precision_score(y_true, scores))
    if y_pred.sum() == 0:
        notes["precision"] = "no clip predicted crossing: precision set to 0 (zero_division=0)"
    if y_true.sum() == 0:
        notes["recall"] = "no crossing clip in the split: recall set to 0 (zero_division=0)"
    out["majority_baseline"] = float(max(y_true.mean(), 1 - y_true.mean()))
    out["confusion"] = skm.confusion_matrix(y_true, y_pred, labels=[0, 1]).tolist()
    out["ci95"] = bootstrap_ci(y_true, y_pred, groups, n_boot=n_boot, seed=seed)
    if len(set(groups)) < 2:
        notes["ci95"] = "a single sequence: the bootstrap over sequences cannot vary"
    out["notes"] = notes
    return out


def absent_split(reason):
    out = {"n": 0, "n_sequences": 0, "absent": True, **{k: None for k in METRIC_KEYS}, "confusion": None,
           "ci95": {"accuracy": None, "f1": None}, "notes": {"absent": reason}}
    return out


# ---------------------------------------------------------------- running a model

@torch.no_grad()
def predict(model, data, cfg, desc=None):
    """Softmax P(crossing), labels and the mean unweighted CE loss over `data` (a Dataset, in its
    order, or a ready DataLoader)."""
    from .data.datasets import make_loader

    device = torch.device(cfg.device)
    model.eval()
    if isinstance(data, torch.utils.data.DataLoader):
        loader = data
    else:
        loader = make_loader(data, cfg.batch_size, shuffle=False, seed=cfg.seed, workers=cfg.workers)
    scores, labels, loss_sum = [], [], 0.0
    for x, y in _progress(loader, desc):
        logits = model(x.to(device)).float()
        y = y.to(device)
        loss_sum += torch.nn.functional.cross_entropy(logits, y, reduction="sum").item()
        scores.append(torch.softmax(logits, 1)[:, 1].cpu())
        labels.append(y.cpu())
    if not scores:
        return np.zeros(0), np.zeros(0, np.int64), float("nan")
    scores, labels = torch.cat(scores).numpy(), torch.cat(labels).numpy()
    return scores, labels, loss_sum / len(labels)


def evaluate_model(model, test_sets, cfg, progress=True):
    """{split: metrics} for every name in SPLITS; `test_sets` = {domain: Dataset with .seq_ids}."""
    splits, pooled = {}, ([], [], [])
    for domain in DOMAINS:
        ds = test_sets.get(domain)
        if ds is None or len(ds) == 0:
            splits[domain] = absent_split(f"no {domain} test clips (domain not given or empty)")
            continue
        scores, labels, _ = predict(model, ds, cfg, desc=f"test {domain}" if progress else None)
        groups = [f"{domain}/{s}" for s in ds.seq_ids]
        splits[domain] = split_metrics(labels, scores, groups, cfg.bootstrap, cfg.seed)
        for acc, v in zip(pooled, (labels, scores, groups)):
            acc.extend(v)
    if pooled[0]:
        splits["combined"] = split_metrics(*pooled, n_boot=cfg.bootstrap, seed=cfg.seed)
    else:
        splits["combined"] = absent_split("no test clips in any domain")
    return splits


def metrics_document(cfg, best_epoch, audit, splits):
    """The metrics.json document (shape fixed by issue 2)."""
    return {
        "protocol": cfg.protocol,
        "best_epoch": best_epoch,
        "leakage": {k: float(audit[k]) for k in ("test_clips_from_train_sequences",
                                                 "test_clips_sharing_frames_with_train",
                                                 "test_clips_adjacent_to_train")},
        "splits": splits,
    }


def write_metrics(doc, path):
    from .atomic import atomic_path

    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=2) + "\n")


def format_table(doc):
    """Plain-text summary of a metrics document, for the terminal."""
    leaky = " (leaky: clip-level split)" if doc["protocol"] == "paper" else ""
    lines = [f"protocol {doc['protocol']}{leaky}, best epoch {doc['best_epoch']}; CI: 95 %, bootstrap over test sequences",
             f"{'split':<14} {'clips':>6} {'seqs':>5} {'acc':>7} {'f1':>7} {'prec':>7} {'rec':>7} {'bal':>7} "
             f"{'auc':>7} {'major':>7}  acc 95% CI"]
    fmt = lambda v: f"{v:7.4f}" if isinstance(v, float) else f"{'-':>7}"  # noqa: E731
    for name in SPLITS:
        m = doc["splits"][name]
        if m["absent"]:
            lines.append(f"{name:<14} {'absent':>6}")
            continue
        ci = m["ci95"]["accuracy"]
        lines.append(f"{name:<14} {m['n']:>6} {m.get('n_sequences', '-'):>5} " + " ".join(fmt(m[k]) for k in (
            "accuracy", "f1", "precision", "recall", "balanced_accuracy", "roc_auc", "majority_baseline"))
            + f"  [{ci[0]:.3f}, {ci[1]:.3f}]")
    return "\n".join(lines)


def evaluate(checkpoint, out_dir=None, overrides=None, progress=True):
    """Evaluate `checkpoint` on the test splits of its config (with `overrides`, e.g. other data
    roots or `protocol`); writes `out_dir/metrics.json` (+ split_bars.png, confusion.png) and
    returns the document."""
    from . import config as config_mod
    from .data.datasets import prepare
    from .train import load_checkpoint, load_model, set_threads

    checkpoint = Path(checkpoint)
    model, cfg = load_model(checkpoint)
    best_epoch = int(load_checkpoint(checkpoint)["epoch"])
    cfg = config_mod.from_dict(overrides or {}, base=cfg, source="command line")
    set_threads(cfg)
    model.to(torch.device(cfg.device))
    out_dir = Path(out_dir) if out_dir else checkpoint.parent / f"evaluate-{checkpoint.stem}"
    out_dir.mkdir(parents=True, exist_ok=True)
    prep = prepare(cfg, out_dir)
    splits = evaluate_model(model, prep.test, cfg, progress=progress)
    doc = metrics_document(cfg, best_epoch, prep.audit, splits)
    write_metrics(doc, out_dir / "metrics.json")
    from .report import plot_confusions, plot_split_bars

    plot_split_bars(splits, out_dir / "split_bars.png", title=f"({cfg.protocol}, {checkpoint.name})")
    plot_confusions(splits, out_dir / "confusion.png", title=f"{cfg.protocol} protocol, {checkpoint.name}")
    return doc


def _progress(it, desc):
    if desc is None:
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, leave=False, dynamic_ncols=True)


# ---------------------------------------------------------------- CLI

def add_arguments(p):
    from .config import add_override_args

    p.add_argument("checkpoint", help="best.pt / last.pt of a run")
    p.add_argument("--out", help="output folder (default: <checkpoint dir>/evaluate-<name>)")
    add_override_args(p)


def main(args):
    from .config import overrides_from_args
    from .train import one_line_warnings

    one_line_warnings()
    if not Path(args.checkpoint).is_file():
        raise PedsnnError(f"{args.checkpoint}: checkpoint not found")
    doc = evaluate(args.checkpoint, args.out, overrides_from_args(args))
    print(format_table(doc))
    out = Path(args.out) if args.out else Path(args.checkpoint).parent / f"evaluate-{Path(args.checkpoint).stem}"
    print(f"wrote {out / 'metrics.json'}")
