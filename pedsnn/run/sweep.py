"""`pedsnn sweep`: many training runs (conditions x seeds) as Ray tasks, with paired statistics.

This module is the sweep's definition (the file, the presets, each trial's config and folder);
sweep_run.py runs it on Ray, sweep_summary.py computes summary.json, sweep_report.py writes the
report.

    SWEEP.yaml
        base:       {any `pedsnn train` config keys, data roots included}
        conditions: {name: {overrides}, ...}
        seeds:      [42, 43, 44]
        baseline:   name of a condition

    DIR/sweep.yaml                         the resolved sweep (a rerun with another one is refused)
    DIR/trials/<condition>/seed-<s>/       an ordinary run folder, as `pedsnn train` writes it
    DIR/logs/<condition>-seed-<s>.log      the trial's training log
    DIR/summary.json, DIR/report.md, DIR/sweep.png, DIR/ops_accuracy.png

Each trial is `train(cfg, run_dir, resume=True)` in a Ray task with `num_cpus=cpus_per_trial`
(threads set to match, no loader workers). Without `--address` a local Ray runtime with the
machine's CPUs is started and shut down; with it, the sweep joins that cluster, whose workers
must see the data roots and DIR at the same paths (checked in a Ray task first).

Resumable: a trial whose metrics.json exists and whose config.yaml equals its resolved config is
skipped; an interrupted one continues from its last.pt. A failing trial is retried, then recorded
as failed with its one-line error while the others go on.

The primary endpoint (`primary_endpoint`): combined balanced accuracy against the baseline from
every trial's test_predictions.csv, by a bootstrap of seeds then test sequences, Holm-adjusted,
with an equivalence test (docs/statistics.md). Descriptive beside it (per condition, test split,
metric, over seeds): mean, sd, and a 95 % t-interval of the mean; the paired difference against
the baseline with its t-interval and an uncorrected paired t-test. Per condition also the operations per clip of its model (dense
MACs, effective MACs and effective ACs, never added; an fp32 energy estimate: OPS_NOTE) beside its
combined accuracy.
"""

import dataclasses
import os
import shutil
from pathlib import Path

import yaml

from .. import config as config_mod
from ..config import DOMAINS
from ..errors import PedsnnError
from ..infra.atomic import atomic_path
from ..infra.paths import check_apart
from .rundir import DemoDir, RunDir, SweepDir


METRICS = ("accuracy", "f1", "balanced_accuracy", "roc_auc", "recall")  # recall per domain: the adverse-weather finding
ROOT_KEYS = (*DOMAINS, "jaad_split_ids", "test_data")  # what the workers must be able to read
SET_BY_SWEEP = ("seed", "threads", "workers")  # per-trial keys the sweep sets itself
PRESETS = ("ablation", "baselines", "intent")
# the presets' training budget: the demo's "small" settings, 8 epochs of at most 1000 clips (about
# 1.5 min a one-thread Conv-SNN trial on 2 cores, convann / rgbcnn 2-3x that, events-logreg seconds);
# testing on the fixed test set adds to it (docs/results.md)
ABLATION_TRAINING = dict(epochs=8, max_train_clips=1000, bootstrap=1000)
ABLATION_CONDITIONS = {
    "paper": {},
    "frame-aug": {"augment_mode": "frame"},
    "no-aug": {"augment": False},
    "no-oversample": {"oversample_jaad": False},
    "no-class-weights": {"class_weights": False},
    "paper-protocol": {"protocol": "paper"},
    # conv1 on frame - 127/255, so its zero padding is "no event" (docs/model.md#padding)
    "pad-neutral": {"pad_mode": "neutral"},
}
# the baselines preset: the Conv-SNN beside the same network without spikes, the same network on
# the RGB frames of the same clips, and a logistic regression on event statistics
BASELINE_CONDITIONS = {
    "convsnn": {},
    "convann": {"model": "convann"},
    "rgbcnn": {"model": "rgbcnn", "input": "rgb"},
    "events-logreg": {"model": "events-logreg"},
}
# the intent preset: does the Conv-SNN anticipate? On the intent data (docs/synthetic-data.md) beside
# the spatial floor and the event-count floor, on whole frames and on pedestrian crops, 5 seeds, 10
# epochs of at most 1500 clips; every trial's probes are tested across the seeds (summary.json
# "probes") and the data's box ceilings stand beside them
INTENT_CONDITIONS = {
    "convsnn": {},
    "events-map-logreg": {"model": "events-map-logreg"},
    "events-logreg": {"model": "events-logreg"},
    # the same on 64x64 crops around the pedestrian (docs/data.md#crops): the body fills the frame
    "convsnn-crop": {"input_crop": "pedestrian"},
    "events-map-logreg-crop": {"model": "events-map-logreg", "input_crop": "pedestrian"},
}
INTENT_TRAINING = dict(task="intent", epochs=10, max_train_clips=1500, bootstrap=1000)
PRESET_CONDITIONS = {"ablation": (ABLATION_CONDITIONS, "paper"), "baselines": (BASELINE_CONDITIONS, "convsnn"),
                     "intent": (INTENT_CONDITIONS, "convsnn")}
PRESET_SEEDS = [42, 43, 44, 45, 46]
# the presets' fixed, independent test set (docs/statistics.md#power): sequences of the same kind as
# the training data, synthesised with another seed, 150 per domain, the same for every trial
TEST_SET = dict(seed=1, sequences=150)
# the folders of DIR that hold a preset's data (prepare_preset): the sweep reads them, never writes them
PRESET_DATA = ("data", "data-intent", "data-test", "data-intent-test")


# ---------------------------------------------------------------- the sweep definition

def _absolute(base, folder):
    """Data roots and cache_dir relative to the sweep file's folder -> absolute paths (Ray workers
    do not share the driver's working directory)."""
    out = dict(base)
    for k in (*ROOT_KEYS, "cache_dir"):
        if isinstance(out.get(k), str) and not os.path.isabs(out[k]):
            out[k] = str((Path(folder) / out[k]).resolve())
    return out


def check_sweep(d, source):
    """A sweep mapping -> {base, conditions, seeds, baseline} (types checked, lists normalised)."""
    if not isinstance(d, dict):
        raise PedsnnError(f"{source}: expected a mapping with base, conditions, seeds, baseline")
    unknown = sorted(set(d) - {"base", "conditions", "seeds", "baseline"})
    if unknown:
        raise PedsnnError(f"{source}: unknown key(s) {', '.join(unknown)}; expected base, conditions, seeds, baseline")
    base, conditions = d.get("base") or {}, d.get("conditions")
    seeds, baseline = d.get("seeds"), d.get("baseline")
    if not isinstance(base, dict):
        raise PedsnnError(f"{source}: 'base' must be a mapping of config keys")
    if not isinstance(conditions, dict) or not conditions:
        raise PedsnnError(f"{source}: 'conditions' must map condition names to overrides (may be {{}})")
    for name, ov in conditions.items():
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            raise PedsnnError(f"{source}: condition name {name!r} must be a plain folder name")
        if ov is not None and not isinstance(ov, dict):
            raise PedsnnError(f"{source}: condition '{name}' must be a mapping of config overrides")
    if (not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds)
            or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)):
        raise PedsnnError(f"{source}: 'seeds' must be a list of distinct integers")
    if baseline not in conditions:
        raise PedsnnError(f"{source}: 'baseline' must name one of the conditions ({', '.join(conditions)})")
    for k in SET_BY_SWEEP:
        if k in base or any(k in (ov or {}) for ov in conditions.values()):
            raise PedsnnError(f"{source}: '{k}' is set by the sweep (seeds, --cpus-per-trial); leave it out")
    config_mod.check_keys(base, f"{source}: base")  # the base's own mistakes, before Ray starts
    return {"base": base, "conditions": {n: dict(ov or {}) for n, ov in conditions.items()},
            "seeds": list(seeds), "baseline": baseline}


def load_sweep(path):
    path = Path(path)
    d = config_mod.read_yaml(path, "sweep file")
    sweep = check_sweep(d, str(path))
    sweep["base"] = _absolute(sweep["base"], path.parent)
    return sweep


def preset_task(preset):
    return "intent" if preset == "intent" else "recognition"


def preset_test_dir(out_dir, preset):
    """DIR/data-test (DIR/data-intent-test): the preset's fixed test set."""
    data = DemoDir(Path(out_dir).resolve()).data_for(preset_task(preset))
    return data.with_name(data.name + "-test")


def preset_sweep(out_dir, preset="ablation"):
    """A preset on the data `prepare_preset` wrote, under the grouped protocol, 5 seeds, every
    trial tested on the same fixed test set: `ablation` (the paper's questions) and `baselines`
    (the four models) on DIR/data, `intent` (the Conv-SNN beside the two event floors) on
    DIR/data-intent."""
    data = DemoDir(Path(out_dir).resolve()).data_for(preset_task(preset))
    base = {**{d: str(data / d) for d in DOMAINS}, "test_data": str(preset_test_dir(out_dir, preset)),
            "cache_dir": str(Path(out_dir).resolve() / ".cache"), "protocol": "grouped",
            **(INTENT_TRAINING if preset == "intent" else ABLATION_TRAINING)}
    conditions, baseline = PRESET_CONDITIONS[preset]
    return {"base": base, "conditions": {c: dict(ov) for c, ov in conditions.items()},
            "seeds": list(PRESET_SEEDS), "baseline": baseline}


def prepare_preset(out_dir, preset="ablation", log=print):
    """Synthesise the preset's data once (a marker file says each is complete): the training data
    (the demo's at size small: DIR/data, or DIR/data-intent) and its fixed test set (TEST_SET)."""
    from .demo import run_synth

    Path(out_dir).mkdir(parents=True, exist_ok=True)
    task = preset_task(preset)
    run_synth(out_dir, seed=0, size="small", log=log, task=task)
    run_synth(out_dir, seed=TEST_SET["seed"], size="small", log=log, task=task,
              data=preset_test_dir(out_dir, preset), sequences=TEST_SET["sequences"])


def trial_config(sweep, condition, seed, cpus_per_trial):
    """The resolved Config of one trial (PedsnnError for an invalid one)."""
    d = {**sweep["base"], **sweep["conditions"][condition], "seed": seed, "threads": cpus_per_trial, "workers": 0}
    return config_mod.from_dict(d, source=f"sweep condition '{condition}'")


def trial_dir(out_dir, condition, seed):
    return SweepDir(out_dir).trial(condition, seed).root


def _comparable(cfg_dict):
    return {k: v for k, v in cfg_dict.items() if k not in ("threads", "workers")}


def trial_finished(run_dir, cfg):
    """report.md is there (a trial writes it last: a trial killed while probing after metrics.json is
    not finished, and its rerun re-evaluates it) and config.yaml is this trial's resolved config."""
    run_dir = Path(run_dir)
    run = RunDir(run_dir)
    if not run.metrics.is_file() or not run.report.is_file() or not run.config.is_file():
        return False
    try:
        saved = config_mod.load(run.config)
    except PedsnnError:
        return False
    return _comparable(dataclasses.asdict(saved)) == _comparable(dataclasses.asdict(cfg))


def _preset_data(out_dir, root):
    """Whether `root` lies in one of DIR's preset data folders (PRESET_DATA), which a sweep never writes."""
    r = Path(root).expanduser().resolve()
    return any(r.is_relative_to((Path(out_dir) / name).resolve()) for name in PRESET_DATA)


def extends(sweep, old) -> bool:
    """Whether `sweep` only adds conditions or seeds to `old` (same base and baseline, every old
    condition unchanged): its finished trials stay valid, so the folder is reused as it is."""
    return (isinstance(old, dict) and sweep["base"] == old.get("base") and sweep["baseline"] == old.get("baseline")
            and set(old.get("seeds") or []) <= set(sweep["seeds"])
            and all(sweep["conditions"].get(c) == ov for c, ov in (old.get("conditions") or {}).items()))


def check_out_dir(out_dir, sweep, overwrite, write=True):
    """Refuse a DIR made by another sweep (unless overwrite; one that `extends` it is welcome) or
    lying over, inside or around a data root (a preset's own data in DIR/data*, PRESET_DATA,
    aside); with `write`, replace another sweep's trials (overwrite) and write DIR/sweep.yaml."""
    out_dir = Path(out_dir)
    roots = ([(f"{k} data root", sweep["base"].get(k)) for k in ROOT_KEYS]
             + [(f"{k} data root of condition '{c}'", ov.get(k)) for c, ov in sweep["conditions"].items()
                for k in ROOT_KEYS if isinstance(ov.get(k), str)])
    check_apart([(role, r) for role, r in roots if r is None or not _preset_data(out_dir, r)], out_dir, "sweep folder")
    stored = SweepDir(out_dir).spec
    if stored.is_file():
        old = config_mod.read_yaml(stored, "sweep folder's sweep.yaml")
        if old != sweep and not extends(sweep, old):
            if not overwrite:
                changed = sorted(k for k in sweep if old.get(k) != sweep[k]) if isinstance(old, dict) else ["all"]
                raise PedsnnError(f"{out_dir}: holds another sweep ({', '.join(changed)} changed); "
                                  f"use --overwrite to replace it or choose another --out")
            if write:
                shutil.rmtree(SweepDir(out_dir).trials, ignore_errors=True)
    elif SweepDir(out_dir).trials.exists() and not overwrite:
        raise PedsnnError(f"{out_dir}: has trials/ but no sweep.yaml; use --overwrite or another --out")
    if not write:
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(stored) as tmp:
        Path(tmp).write_text(yaml.safe_dump(sweep, sort_keys=False))
