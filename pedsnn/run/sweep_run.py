"""Running a sweep (pedsnn.run.sweep) on Ray: each trial a Ray task, retried once, resumable;
then summary.json (sweep_summary.py) and report.md (sweep_report.py)."""

import dataclasses
import os
import time
from pathlib import Path

from .. import config as config_mod
from ..config import DOMAINS
from ..errors import PedsnnError, one_line_warnings, require
from ..infra.locks import folder_lock
from .raytools import START_DEADLINE_S, check_capacity, wait_one
from .rundir import SweepDir, read_json
from .sweep import ROOT_KEYS, check_out_dir, trial_config, trial_dir, trial_finished
from .sweep_report import write_report
from .sweep_summary import summarize


def _recorded_seconds(out_dir):
    """{(condition, seed): seconds} of the trials an earlier run of this sweep timed (its
    summary.json): a rerun keeps the durations of the trials it does not train again."""
    try:
        doc = read_json(SweepDir(out_dir).summary) or {}
    except ValueError:  # a damaged summary is rewritten at the end; only its timings are lost
        doc = {}
    return {(t["condition"], t["seed"]): t["seconds"] for t in doc.get("trials", [])
            if t.get("status") == "done" and t.get("seconds") is not None}


def run_trial(cfg_dict, run_dir, log_path):
    """One trial (inside a Ray worker): {"ok": True, "seconds"} or {"ok": False, "error": one line}."""
    from .train import train

    one_line_warnings()
    t0 = time.time()
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    try:
        # the trial's lock: a `pedsnn train --resume` into it (or another sweep's trial) is refused
        with folder_lock(run_dir, "trial folder"), open(log_path, "a") as f:
            def log(msg):
                f.write(f"{msg}\n")
                f.flush()
            train(config_mod.from_dict(cfg_dict), run_dir, resume=True, progress=False, log=log)
        return {"ok": True, "seconds": round(time.time() - t0, 1)}
    except PedsnnError as e:
        return {"ok": False, "error": str(e)}
    except Exception as e:  # noqa: BLE001 -- any crash is this trial's failure, not the sweep's
        lines = str(e).strip().splitlines()
        return {"ok": False, "error": f"{type(e).__name__}: {lines[0] if lines else ''}".rstrip(": ")}


def unreadable_roots(roots):
    """The roots of `roots` that this process cannot list (run inside a Ray task)."""
    bad = []
    for r in roots:
        try:
            os.listdir(r)
        except OSError:
            bad.append(r)
    return bad


def check_roots_on_workers(ray, roots, deadline=START_DEADLINE_S):
    try:
        bad = ray.get(ray.remote(num_cpus=0)(unreadable_roots).remote(sorted(roots)), timeout=deadline)
    except ray.exceptions.GetTimeoutError:
        raise PedsnnError(f"the Ray cluster started no worker within {deadline:g} s (to check that the data roots "
                          "are readable there); check the cluster with `ray status`") from None
    if bad:
        raise PedsnnError(f"{bad[0]}: data root not readable from the Ray workers; data roots must be on "
                          f"storage every worker sees at the same path")


def fill_cache(cfg_dict):
    from ..data.datasets import load_sequences

    load_sequences(config_mod.from_dict(cfg_dict), progress=False)


def warm_caches(ray, cfgs):
    """Fill each distinct frame cache once, before trials that share it start together."""
    keys = {}
    for cfg in cfgs:
        if cfg.cache_dir:
            keys.setdefault((tuple(getattr(cfg, d) for d in DOMAINS), cfg.test_data, cfg.cache_dir), cfg)
    task = ray.remote(num_cpus=1)(fill_cache)
    pending, state = [task.remote(dataclasses.asdict(c)) for c in keys.values()], {}
    try:
        while pending:
            for ref in wait_one(ray, pending, 1, state=state):
                pending.remove(ref)
                try:
                    ray.get(ref)
                except Exception:  # noqa: BLE001 -- a bad root shows up as that trial's error instead
                    pass
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def run_sweep(sweep, out_dir, cpus_per_trial=1, max_retries=1, overwrite=False, progress=True, log=print):
    """Run (or resume) every trial on the Ray runtime already initialised (`raytools.start_ray`),
    holding the sweep folder's lock; write summary and report. Returns the summary document."""
    ray = require("ray", "ray", "pedsnn sweep")

    out_dir = Path(out_dir).resolve()
    with folder_lock(out_dir, "sweep folder"):  # one sweep per folder: a second one, or --overwrite, is refused
        return _run_sweep(ray, sweep, out_dir, cpus_per_trial, max_retries, overwrite, progress, log)


def _run_sweep(ray, sweep, out_dir, cpus_per_trial, max_retries, overwrite, progress, log):
    from tqdm import tqdm

    check_capacity(ray, cpus_per_trial)  # a trial that can never be scheduled would wait forever
    check_out_dir(out_dir, sweep, overwrite)
    trials, failed = [], {}
    for cond in sweep["conditions"]:
        for seed in sweep["seeds"]:
            try:
                cfg = trial_config(sweep, cond, seed, cpus_per_trial)
            except PedsnnError as e:  # an invalid condition fails its trials, not the sweep
                failed[(cond, seed)] = {"error": str(e), "attempts": 0}
                continue
            trials.append((cond, seed, cfg))
    roots = {getattr(cfg, k) for _, _, cfg in trials for k in ROOT_KEYS if getattr(cfg, k)}
    check_roots_on_workers(ray, roots)

    todo = [(c, s, cfg) for c, s, cfg in trials if not trial_finished(trial_dir(out_dir, c, s), cfg)]
    warm_caches(ray, [cfg for _, _, cfg in todo])
    n_total = len(sweep["conditions"]) * len(sweep["seeds"])
    log(f"sweep: {n_total} trials, {n_total - len(todo) - len(failed)} finished before, {len(todo)} to run"
        + (f", {len(failed)} with an invalid config" if failed else ""))
    task = ray.remote(run_trial).options(num_cpus=cpus_per_trial, max_retries=0)
    attempts, pending, seconds = {}, {}, _recorded_seconds(out_dir)

    def submit(c, s, cfg):
        attempts[(c, s)] = attempts.get((c, s), 0) + 1
        ref = task.remote(dataclasses.asdict(cfg), str(trial_dir(out_dir, c, s)),
                          str(SweepDir(out_dir).log(c, s)))
        pending[ref] = (c, s, cfg)

    for t in todo:
        submit(*t)
    bar = tqdm(total=n_total, initial=n_total - len(todo) - len(failed), unit="trial", desc="sweep",
               dynamic_ncols=True, disable=not progress)
    bar.set_postfix(running=len(pending), failed=len(failed))
    state = {}
    try:
        while pending:
            for ref in wait_one(ray, pending, cpus_per_trial, state=state):
                c, s, cfg = pending.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as e:  # noqa: BLE001 -- the worker died (killed, out of memory)
                    res = {"ok": False, "error": f"{type(e).__name__}: {str(e).strip().splitlines()[0]}"}
                if res["ok"]:
                    seconds[(c, s)] = res["seconds"]
                    bar.update(1)
                elif attempts[(c, s)] <= max_retries:
                    log(f"sweep: {c} seed {s} failed ({res['error']}); retrying")
                    submit(c, s, cfg)
                else:
                    failed[(c, s)] = {"error": res["error"], "attempts": attempts[(c, s)]}
                    log(f"sweep: {c} seed {s} failed after {attempts[(c, s)]} attempt(s): {res['error']}")
            bar.set_postfix(running=len(pending), failed=len(failed))
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        bar.close()
    doc = summarize(out_dir, sweep, failed, seconds)
    write_report(out_dir, doc)
    return doc
