"""Training the Conv-SNN (SPEC §5), or the baseline that `model` names, and `pedsnn train`.

One readable loop, in the paper's Algorithm 1 order:

    for epoch in 1..epochs:
        train one pass (class-weighted CE, AdamW, grad-norm clip)
        validate on the union of the validation splits
        ReduceLROnPlateau(val acc); best.pt when val acc > best + delta, else patience += 1
        last.pt (everything needed to continue), history.csv

Resuming: `last.pt` holds model, optimizer, scheduler, early-stopping state, RNG states, history
and the epoch, and is replaced atomically after every epoch, so a kill loses at most the epoch in
progress. The data order and augmentation of epoch e depend only on (seed, e), so a resumed run
ends with exactly the weights of an uninterrupted one.
"""

import csv
import dataclasses
import json
import math
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

from . import config as config_mod
from .allocator import keep_freed_memory
from .atomic import atomic_path
from .errors import PedsnnError

CHECKPOINT_KEYS = ("model", "optimizer", "scheduler", "early_stop", "rng", "history", "epoch", "config")
# keys that may differ when resuming: they do not change what is computed
RESUME_FREE_KEYS = {"workers", "threads", "device", "epochs", "bootstrap", "cache_dir"}
HISTORY_FIELDS = ("epoch", "loss", "val_loss", "val_accuracy", "val_f1", "val_precision", "val_recall",
                  "lr", "best", "seconds")


# ---------------------------------------------------------------- seeding and RNG state

def seed_everything(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state():
    np_state = np.random.get_state(legacy=False)
    np_state["state"]["key"] = torch.from_numpy(np_state["state"]["key"].astype(np.int64))
    return {"torch": torch.get_rng_state(), "numpy": np_state, "random": random.getstate()}


def set_rng_state(state):
    torch.set_rng_state(state["torch"])
    np_state = state["numpy"]
    np_state["state"]["key"] = np_state["state"]["key"].numpy().astype(np.uint32)
    np.random.set_state(np_state)
    random.setstate(state["random"])


def set_threads(cfg):
    keep_freed_memory()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)


# ---------------------------------------------------------------- checkpoints

def save_checkpoint(state, path):
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path):
    """Load and check a checkpoint dict; any damage is a PedsnnError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise PedsnnError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, garbage bytes, foreign pickle: all mean "damaged"
        raise PedsnnError(f"{path}: damaged checkpoint, cannot be read ({type(e).__name__}: "
                          f"{str(e).splitlines()[0] if str(e) else 'no detail'}); delete it to start over") from None
    if not isinstance(state, dict):
        raise PedsnnError(f"{path}: damaged checkpoint (not a checkpoint dict)")
    missing = [k for k in ("model", "config", "epoch") if k not in state]
    if missing:
        raise PedsnnError(f"{path}: damaged checkpoint (missing {', '.join(missing)})")
    return state


def load_model(path):
    """(model in eval mode on CPU, Config) from a best.pt / last.pt checkpoint; the model is the
    one its saved config names (`model`, default convsnn)."""
    from .model.registry import build_model

    state = load_checkpoint(path)
    cfg = config_mod.from_dict(state["config"], source=f"{path} (saved config)")
    model = build_model(cfg)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as e:
        raise PedsnnError(f"{path}: checkpoint weights do not fit the {cfg.model} model ({str(e).splitlines()[0]})") from None
    return model.eval(), cfg


def _check_resume(cfg, state, path):
    saved = state["config"]
    now = dataclasses.asdict(cfg)
    diff = sorted(k for k in now if k not in RESUME_FREE_KEYS and now[k] != saved.get(k))
    if diff:
        raise PedsnnError(f"{path}: cannot resume with a different config ({', '.join(diff)} changed); "
                          f"use another --out or the run's config.yaml")
    missing = [k for k in CHECKPOINT_KEYS if k not in state]
    if missing:
        raise PedsnnError(f"{path}: damaged checkpoint (missing {', '.join(missing)})")


# ---------------------------------------------------------------- one epoch

def train_one_epoch(model, loader, optimizer, loss_fn, cfg, epoch, progress=True):
    """One pass over `loader`; returns the mean training loss (class-weighted if configured)."""
    from tqdm import tqdm

    device = torch.device(cfg.device)
    model.train()
    total, n = 0.0, 0
    bar = tqdm(loader, desc=f"epoch {epoch}/{cfg.epochs}", leave=False, dynamic_ncols=True, disable=not progress)
    for x, y in bar:
        x, y = x.to(device), y.to(device)
        loss = loss_fn(model(x), y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        optimizer.step()
        total += loss.item() * len(y)
        n += len(y)
        bar.set_postfix(loss=f"{total / n:.4f}")
    return total / max(n, 1)


def validate(model, val_data, cfg, progress=True):
    """Accuracy, F1, precision, recall (crossing class) and unweighted loss on the validation set."""
    from .evaluate import predict
    from sklearn import metrics as skm

    scores, labels, loss = predict(model, val_data, cfg, desc="validate" if progress else None)
    pred = (scores > 0.5).astype(np.int64)
    kw = dict(pos_label=1, zero_division=0)
    return {"val_loss": loss, "val_accuracy": float(skm.accuracy_score(labels, pred)),
            "val_f1": float(skm.f1_score(labels, pred, **kw)),
            "val_precision": float(skm.precision_score(labels, pred, **kw)),
            "val_recall": float(skm.recall_score(labels, pred, **kw))}


# ---------------------------------------------------------------- the run

def train(cfg, run_dir, resume=False, progress=True, log=print):
    """Train into `run_dir`, evaluate the best checkpoint, write metrics.json and report.md.

    With `resume`, continue from `run_dir/last.pt` (or start fresh if there is none yet); a run
    that already finished is only re-evaluated if its metrics.json is missing.
    """
    from .data.datasets import make_loader, prepare
    from .model.registry import build_model

    run_dir = Path(run_dir)
    last, best = run_dir / "last.pt", run_dir / "best.pt"
    state = None
    if resume and last.exists():
        state = load_checkpoint(last)
        _check_resume(cfg, state, last)
    elif not resume and (last.exists() or best.exists()):
        raise PedsnnError(f"{run_dir}: already holds a run (last.pt); pass --resume to continue it "
                          f"or choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    set_threads(cfg)
    seed_everything(cfg.seed)
    config_mod.save(cfg, run_dir / "config.yaml")

    prep = prepare(cfg, run_dir, progress=progress)  # also writes run_dir/split_manifest.json
    data_hash = prep.manifest.get("hash")
    if state is not None and state.get("data_hash") != data_hash:
        raise PedsnnError(f"{last}: the data changed since this run started (split hash "
                          f"{state.get('data_hash')} -> {data_hash}); start a new run")
    if len(prep.train) == 0 or len(prep.val) == 0:
        raise PedsnnError(f"{run_dir}: no training or validation clips (train {len(prep.train)}, "
                          f"val {len(prep.val)}); give more or longer sequences")

    if cfg.model == "events-logreg":  # no gradient training: one fit, then the same evaluation
        if state is None:
            fit_events_logreg(cfg, prep, run_dir, data_hash, progress, log)
        return finish(run_dir, prep, cfg, progress=progress, log=log)

    device = torch.device(cfg.device)
    model = build_model(cfg).to(device)
    # fused: one kernel for all parameters (0.5 ms a step instead of 3.9 ms on 2 cores here)
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps,
                                  weight_decay=cfg.weight_decay, fused=True)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, mode="max", factor=cfg.plateau_factor,
                                                           patience=cfg.plateau_patience)
    weight = prep.class_weights.to(device) if cfg.class_weights else None
    loss_fn = torch.nn.CrossEntropyLoss(weight=weight)
    early = {"best_accuracy": -math.inf, "best_epoch": 0, "bad_epochs": 0, "stopped": None}
    history, start = [], 1
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        early, history, start = state["early_stop"], state["history"], state["epoch"] + 1
        if (early["stopped"] or "").startswith("reached max epochs") and cfg.epochs > state["epoch"]:
            early["stopped"] = None  # resumed with a larger --epochs: keep going
        set_rng_state(state["rng"])
        log(f"resuming {run_dir} after epoch {state['epoch']}" + (f" ({early['stopped']})" if early["stopped"] else ""))

    # loaders built once: their worker processes persist; the sampler reads the epoch at iteration
    train_loader = make_loader(prep.train, cfg.batch_size, shuffle=True, seed=cfg.seed, workers=cfg.workers, epoch=start)
    val_loader = make_loader(prep.val, cfg.batch_size, shuffle=False, seed=cfg.seed, workers=cfg.workers)
    for epoch in range(start, cfg.epochs + 1):
        if early["stopped"]:
            break
        t0 = time.time()
        prep.train.set_epoch(epoch)  # order, subsample and augmentation of this epoch: from (seed, epoch)
        lr = optimizer.param_groups[0]["lr"]  # the rate this epoch trained with
        loss = train_one_epoch(model, train_loader, optimizer, loss_fn, cfg, epoch, progress)
        val = validate(model, val_loader, cfg, progress)
        scheduler.step(val["val_accuracy"])
        improved = val["val_accuracy"] > early["best_accuracy"] + cfg.early_stop_delta
        if improved:
            early.update(best_accuracy=val["val_accuracy"], best_epoch=epoch, bad_epochs=0)
        else:
            early["bad_epochs"] += 1
            if early["bad_epochs"] >= cfg.early_stop_patience:
                early["stopped"] = f"early stopping: no val-accuracy gain > {cfg.early_stop_delta} for {early['bad_epochs']} epochs"
        if epoch == cfg.epochs and not early["stopped"]:
            early["stopped"] = f"reached max epochs ({cfg.epochs})"
        history.append({"epoch": epoch, "loss": loss, **val, "lr": lr, "best": improved,
                        "seconds": round(time.time() - t0, 2)})
        ckpt = {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(), "early_stop": dict(early), "rng": rng_state(),
                "history": history, "epoch": epoch, "config": dataclasses.asdict(cfg), "data_hash": data_hash}
        if improved:  # best before last: a kill in between re-runs this epoch and rewrites best.pt
            save_checkpoint({"model": ckpt["model"], "config": ckpt["config"], "epoch": epoch,
                             "val": val, "data_hash": data_hash}, best)
        save_checkpoint(ckpt, last)
        write_history(history, run_dir / "history.csv")
        log(f"epoch {epoch:2d}  loss {loss:.4f}  val acc {val['val_accuracy']:.4f} f1 {val['val_f1']:.4f} "
            f"p {val['val_precision']:.4f} r {val['val_recall']:.4f}  lr {lr:.2e}  "
            f"{history[-1]['seconds']:.0f}s" + ("  *best" if improved else ""))
    del train_loader, val_loader  # ends their worker processes
    if early["stopped"]:
        log(f"training finished: {early['stopped']}; best epoch {early['best_epoch']} "
            f"(val acc {early['best_accuracy']:.4f})")

    return finish(run_dir, prep, cfg, progress=progress, log=log)


def fit_events_logreg(cfg, prep, run_dir, data_hash, progress=True, log=print):
    """events-logreg: fit on the training items (JAAD oversampled, not augmented), validate once,
    and write best.pt = last.pt and a one-row history.csv like a one-epoch run."""
    from .model import logreg
    from .model.registry import build_model

    t0 = time.time()
    model = build_model(cfg)
    weights = prep.class_weights.tolist() if cfg.class_weights else None
    loss = logreg.fit(model, prep.train, weights, seed=cfg.seed)
    val = validate(model, prep.val, cfg, progress)
    stop = "fitted (logistic regression, one pass)"
    history = [{"epoch": 1, "loss": loss, **val, "lr": float("nan"), "best": True, "seconds": round(time.time() - t0, 2)}]
    early = {"best_accuracy": val["val_accuracy"], "best_epoch": 1, "bad_epochs": 0, "stopped": stop}
    ckpt = {"model": model.state_dict(), "optimizer": {}, "scheduler": {}, "early_stop": early, "rng": rng_state(),
            "history": history, "epoch": 1, "config": dataclasses.asdict(cfg), "data_hash": data_hash}
    save_checkpoint({"model": ckpt["model"], "config": ckpt["config"], "epoch": 1, "val": val,
                     "data_hash": data_hash}, run_dir / "best.pt")
    save_checkpoint(ckpt, run_dir / "last.pt")
    write_history(history, run_dir / "history.csv")
    log(f"events-logreg: train log-loss {loss:.4f}  val acc {val['val_accuracy']:.4f} f1 {val['val_f1']:.4f}")


def finish(run_dir, prep, cfg, progress=True, log=print):
    """Evaluate best.pt (no class weights) on the test splits; metrics.json, spike rates, report."""
    from .evaluate import evaluate_model, metrics_document, write_metrics, format_table
    from . import report

    best = load_checkpoint(run_dir / "best.pt")
    model, _ = load_model(run_dir / "best.pt")
    model.to(torch.device(cfg.device))
    splits = evaluate_model(model, prep.test, cfg, progress=progress)
    doc = metrics_document(cfg, int(best["epoch"]), prep.audit, splits)
    write_metrics(doc, run_dir / "metrics.json")
    if hasattr(model, "spike_rates"):  # spiking models only
        _write_json(run_dir / "spike_rates.json", spike_rates_on_test(model, prep.test, cfg))
    report.write_run_report(run_dir)
    log(format_table(doc))
    log(f"wrote {run_dir / 'metrics.json'} and {run_dir / 'report.md'}")
    return doc


@torch.no_grad()
def spike_rates_on_test(model, test_sets, cfg, n_clips=64):
    """Mean spike rate per layer on up to `n_clips` test clips per domain (seeded pick)."""
    rates = {}
    model.eval()
    for domain, ds in test_sets.items():
        if ds is None or len(ds) == 0:
            continue
        rng = np.random.default_rng(cfg.seed)
        idx = rng.choice(len(ds), min(n_clips, len(ds)), replace=False)
        x = torch.stack([torch.as_tensor(ds[int(i)][0]) for i in idx]).to(torch.device(cfg.device))
        rates[domain] = {k: float(v) for k, v in model.spike_rates(x).items()}
        rates[domain]["n_clips"] = len(idx)
    return rates


def write_history(history, path):
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HISTORY_FIELDS, extrasaction="ignore")
        w.writeheader()
        for row in history:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def read_history(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({k: (r[k] == "True" if k == "best" else int(r[k]) if k == "epoch" else float(r[k])) for k in r})
    return out


def _write_json(path, obj):
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.ndarray, torch.Tensor)):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


# ---------------------------------------------------------------- CLI

def add_arguments(p):
    p.add_argument("--config", help="YAML config (default: the shipped paper config; with --resume: the run's config.yaml)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    config_mod.add_override_args(p)


def one_line_warnings():
    """CLI only: data warnings (leaky protocol, absent splits, ...) as `warning: ...` lines
    instead of Python's two-line file:line format."""
    import warnings

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if category.__name__ == "DataWarning":
            print(f"warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def main(args):
    one_line_warnings()
    out = Path(args.out)
    path = args.config
    if path is None and args.resume and (out / "config.yaml").is_file():
        path = out / "config.yaml"
    cfg = config_mod.load(path, config_mod.overrides_from_args(args))
    train(cfg, out, resume=args.resume, progress=not args.no_progress and sys.stderr.isatty())
