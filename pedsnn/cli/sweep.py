"""`pedsnn sweep SWEEP.yaml --out DIR`: many training runs on Ray, with paired statistics
(pedsnn.run.sweep, sweep_run, sweep_summary, sweep_report)."""

import sys
import time

from ..errors import PedsnnError, require
from ..infra.locks import folder_lock
from ..run.raytools import CONNECT_DEADLINE_S, check_local_cpus, start_ray
from ..run.rundir import SweepDir
from ..run.sweep import PRESETS, check_out_dir, load_sweep, prepare_preset, preset_sweep
from ..run.sweep_run import run_sweep


def add_arguments(p):
    p.add_argument("sweep", nargs="?", help="SWEEP.yaml: base, conditions, seeds, baseline")
    p.add_argument("--out", required=True, help="sweep folder (trials/, summary.json, report.md)")
    p.add_argument("--preset", choices=PRESETS,
                   help="built-in sweep instead of SWEEP.yaml, on the demo data, 5 seeds each, tested on one "
                        "fixed test set: ablation (the paper's questions), baselines (convsnn, convann, rgbcnn, "
                        "events-logreg) or intent (convsnn beside events-map-logreg and events-logreg on the "
                        "intent task); probes tested across seeds")
    p.add_argument("--address", help="join this Ray cluster: its HOST:PORT (e.g. head:6379), auto, or ray://head:10001 "
                                     "(Ray Client: needs pip install 'ray[client]'); default: a local runtime. "
                                     f"An address that does not answer within {CONNECT_DEADLINE_S:g} s is an error")
    p.add_argument("--cpus-per-trial", type=int, default=1, help="CPUs (and torch threads) per trial (default 1)")
    p.add_argument("--max-retries", type=int, default=1, help="retries of a failing trial (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace a sweep folder made by another sweep")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args):
    if (args.sweep is None) == (args.preset is None):
        raise PedsnnError("give either SWEEP.yaml or --preset ablation|baselines|intent")
    if args.cpus_per_trial < 1 or args.max_retries < 0:
        raise PedsnnError("--cpus-per-trial must be >= 1 and --max-retries >= 0")
    require("ray", "ray", "pedsnn sweep")  # before minutes of data synthesis
    if not args.address:
        check_local_cpus(args.cpus_per_trial)  # before any work
    sweep = None if args.preset else load_sweep(args.sweep)
    if sweep is not None:
        check_out_dir(args.out, sweep, args.overwrite, write=False)  # before the lock creates anything there
    # the folder's lock for the whole sweep: a second sweep, or --overwrite, into it is refused
    with folder_lock(args.out, "sweep folder"):
        if args.preset:
            prepare_preset(args.out, args.preset)
            sweep = preset_sweep(args.out, args.preset)
        check_out_dir(args.out, sweep, args.overwrite, write=False)  # nothing written before Ray runs
        t0 = time.time()
        ray = start_ray(args.address, args.cpus_per_trial)
        try:
            doc = run_sweep(sweep, args.out, args.cpus_per_trial, args.max_retries, args.overwrite,
                            progress=not args.no_progress and sys.stderr.isatty())
        finally:
            ray.shutdown()
    print(f"sweep: {doc['n_done']} of {doc['n_trials']} trials done, {doc['n_failed']} failed, "
          f"{time.time() - t0:.0f} s; report: {SweepDir(args.out).report}")
    return 1 if doc["n_failed"] else 0
