"""Write the tables of docs/results.md from the committed benchmark files, so that no measured number
is typed by hand: each table sits between `<!-- generated: NAME -->` and `<!-- end generated -->`.

    .venv/bin/python docs/make_results.py           # rewrite the tables in docs/results.md
    .venv/bin/python docs/make_results.py --check   # exit 1 if a table differs from the JSON

tests/test_docs_results.py runs the check. Where several committed files measured the same thing
(the emulator), a cell gives the range over them and the table says how many runs it covers.
"""

import json
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCH = HERE.parent / "benchmarks"
RESULTS = HERE / "results.md"
MAIN, STREAM_TRAINED, CONVERT = "cpu-2core.json", "cpu-2core-stream-trained.json", "cpu-2core-convert.json"
AVX2 = "cpu-2core-avx2.json"  # train and stream on an AVX2-only CPU (no AVX-512): the kernels' avx2 variant
DOMAINS = ("jaad", "carla_normal", "carla_adverse")
SPLIT = {"jaad": "synthetic, JAAD look", "carla_normal": "synthetic, CARLA look (normal)",
         "carla_adverse": "synthetic, CARLA look (adverse)"}


def load(name):
    return json.loads((BENCH / name).read_text())


def span(values, fmt="{:.2f}", unit=""):
    """'a' or 'a–b' (min–max) of the values, with the unit."""
    lo, hi = min(values), max(values)
    text = fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else f"{fmt.format(lo)}–{fmt.format(hi)}"
    return text + unit


def emulator_runs(width):
    """The emulator section at `width` of every committed file that has one."""
    runs = []
    for f in sorted(BENCH.glob("*.json")):
        em = json.loads(f.read_text()).get("emulator")
        if isinstance(em, dict):
            runs += [(f.name, s) for s in em.get("sizes", []) if s["width"] == width]
    return runs


def benchmarks_table():
    main, trained = load(MAIN), load(STREAM_TRAINED)
    big, small = emulator_runs(960), emulator_runs(320)
    tr, st, sx = main["train"], main["stream"], trained["stream"]
    files = ", ".join(sorted({f for f, _ in big}))

    def rows(runs, key):
        return [s[key] for _, s in runs]

    L = ["| benchmark | baseline | pedsnn | ratio | runs |", "|---|---:|---:|---:|---:|",
         f"| emulator, vtest.avi at 960×540, 1 thread (C kernel) | v2e-style loop {span(rows(big, 'reference_fps'))} "
         f"frames/s | {span(rows(big, 'fast_fps'))} frames/s | {span(rows(big, 'ratio'), '{:.0f}', '×')} | {len(big)} |",
         f"| the same, NumPy path (no C compiler) | {span(rows(big, 'reference_fps'))} frames/s "
         f"| {span(rows(big, 'fast_numpy_fps'))} frames/s "
         f"| {span([s['fast_numpy_fps'] / s['reference_fps'] for _, s in big], '{:.0f}', '×')} | {len(big)} |",
         f"| emulator at 320×180, 1 thread (C kernel) | {span(rows(small, 'reference_fps'))} frames/s "
         f"| {span(rows(small, 'fast_fps'), '{:.0f}')} frames/s | {span(rows(small, 'ratio'), '{:.0f}', '×')} "
         f"| {len(small)} |",
         f"| training step, batch {tr['batch']}, T={tr['T']}, {tr['threads']} threads | per-timestep loop "
         f"{tr['reference_clips_per_s']:.1f} clips/s | {tr['fast_clips_per_s']:.1f} clips/s | {tr['ratio']:.2f}× | 1 |"]
    av = load(AVX2)
    at, ast, m = av["train"], av["stream"], av["train"]["machine"]
    L.append(f"| the same on an AVX2-only {m['cpu_model']} (kernels: {m['kernel_variant']}) | "
             f"{at['reference_clips_per_s']:.1f} clips/s | {at['fast_clips_per_s']:.1f} clips/s | {at['ratio']:.2f}× "
             f"(one thread, CPU time: {at['one_thread_cpu']['ratio']:.2f}×) | 1 |")
    for name, s in (("random-init model, moving blob", st), ("trained demo model, its synthetic JAAD look frames", sx)):
        L.append(f"| streaming, {s['threads']} thread, {name} | pure-PyTorch path "
                 f"{s['baseline_torch_path_frames_per_s']:.0f} frames/s | {s['frames_per_s']:.0f} frames/s (median of "
                 f"{len(s['frames_per_s_rounds'])} rounds, {span(s['frames_per_s_rounds'], '{:.0f}')}; p50 "
                 f"{s['latency_ms_p50']:.2f} ms, p99 {s['latency_ms_p99']:.2f} ms) | {s['ratio']:.2f}× | 1 |")
    L.append(f"| streaming, random-init model, on the AVX2-only {m['cpu_model']} | "
             f"{ast['baseline_torch_path_frames_per_s']:.0f} frames/s | {ast['frames_per_s']:.0f} frames/s "
             f"(p50 {ast['latency_ms_p50']:.2f} ms) | {ast['ratio']:.2f}× | 1 |")
    L += ["", f"Emulator rows: the range over the committed runs ({files}); load average while measuring "
          f"{span([s['loadavg'][0] for _, s in big], '{:.1f}')}. The C kernel is "
          f"{span(rows(big, 'c_over_numpy'), '{:.1f}', '×')} its NumPy path at 960×540; both give the same events "
          f"(`identical_events`: {all(s['identical_events'] for _, s in big + small)}). Training: float64 max abs "
          f"difference fast vs reference: logits {tr['float64_max_abs_diff']['logits']:.1g}, gradients "
          f"{tr['float64_max_abs_diff']['grads']:.1e}, BN running statistics "
          f"{tr['float64_max_abs_diff']['bn_running_stats']:.1e}; one paper-scale epoch (55,710 clips) "
          f"≈ {main['epoch_estimate_s']['paper_scale_55710_clips']:.0f} s; load average {tr['load_average_1min']:.1f}. "
          f"Spike rates per layer (lif1, lif2, lif3, lif_fc): random model "
          + ", ".join(f"{v:.3f}" for v in st["spike_rates"].values()) + "; trained model "
          + ", ".join(f"{v:.3f}" for v in sx["spike_rates"].values()) + ". AVX2 rows: "
          f"{AVX2}, float64 max abs difference of the gradients {at['float64_max_abs_diff']['grads']:.1e}, load "
          f"average {at['load_average_1min']:.1f}; the other rows ran on the earlier development machine (its CPU not recorded)."]
    return "\n".join(L)


def convert_table():
    c = load(CONVERT)["convert"]
    runs = {r["workers"]: r for r in c["runs"]}
    one = runs[1]
    def fps(r, key):  # the median, and the rounds' range where there were several
        rounds = r.get(f"{key}_rounds") or []
        spread = f" ({min(rounds):.0f}–{max(rounds):.0f})" if len(rounds) > 1 else ""
        return f"{r[key]:.1f} frames/s{spread}"

    L = ["| conversion, end to end | synchronous pipeline | pedsnn | ratio | all of JAAD (82,032 frames) |",
         "|---|---:|---:|---:|---:|"]
    for w, r in sorted(runs.items()):
        L.append(f"| {w} worker{'s' if w > 1 else ''} | {fps(r, 'baseline_fps')} | {fps(r, 'pedsnn_fps')} "
                 f"| {r['ratio']:.2f}× | {r['pedsnn_jaad_minutes']:.0f} min |")
    for key, name in (("pedsnn_blosc_fps", "`--events-codec blosc`"), ("pedsnn_emulator_threads2_fps", "`--emulator-threads 2`")):
        if key in one:
            L.append(f"| 1 worker, {name} | | {one[key]:.1f} frames/s | | {82032 / one[key] / 60:.0f} min |")
    for key in ("jaad_like", "ego_motion"):
        if key in c:
            r = c[key]
            name = (f"JAAD's clip length ({r['frames_per_clip']} frames), {r['clips'] // r['workers']} clips per worker"
                    if key == "jaad_like" else "the same, a panning camera")
            L.append(f"| {r['workers']} workers, {name} | | {fps(r, 'pedsnn_fps')} | | {r['pedsnn_jaad_minutes']:.0f} min |")
    stages = one["pedsnn_stage_seconds"]
    per = ", ".join(f"{k.replace('events_h5', 'event file')} {v / one['frames'] * 1e3:.1f}"
                    for k, v in sorted(stages.items(), key=lambda kv: -kv[1]))
    writers = [o for o in c["h5_codecs"]["options"] if o["codec"].startswith("pedsnn writer")]
    other = sorted((o for o in c["h5_codecs"]["options"] if o not in writers), key=lambda o: o["size_fraction"])
    codecs = "; ".join(f"{o['codec']}{'' if o['plain_h5py'] else ' (needs hdf5plugin)'} {o['size_fraction']:.1%} "
                       f"at {o['write_cpu_s_per_1M']:.2f} s" for o in writers + other[:1])
    L += ["", f"{c['input']} → {c['size'][0]}×{c['size'][1]}, {c['frames_per_clip']} frames per clip, "
          f"{one['events_per_frame']:,.0f} events per frame, {c['cpus']} cores. CPU ms per frame by stage (1 worker): "
          f"{per}. Event file size (fraction of the raw 24 bytes per event) at CPU seconds per million events "
          f"written: {codecs} (the smallest of the {len(other)} HDF5 filter settings measured beside them; "
          f"`h5_codecs` in the JSON has all)."]
    if "rounds" in c:
        host = c["host_gflops_1thread"]
        L[-1] += (f" Frames/s: the median of {c['rounds']} rounds (their range in brackets); the host's one-thread "
                  f"matmul ran at {host['before']:.0f} GFLOP/s before and {host['after']:.0f} after.")
    runs_h5 = [(k, c[k]) for k in ("jaad_like", "ego_motion") if "events_file_fraction" in c.get(k, {})]
    if runs_h5:
        L[-1] += " The converted event files: " + ", ".join(
            f"{r['events_file_fraction']:.1%} of their raw bytes at {r['events_per_pixel_per_frame']:.2f} events per "
            f"pixel per frame ({k.replace('_', '-')})" for k, r in runs_h5) + "."
    return "\n".join(L)


INTENT = "sweep-intent-summary.json"


def _pt(x):
    return f"{100 * x:+.1f}"


def intent_table():
    """The intent preset: each model's combined balanced accuracy over seeds (hierarchical
    bootstrap), its primary-endpoint verdict against `convsnn`, the probes against ordered, and
    the data's box ceilings."""
    s = load(INTENT)
    prim = s["primary"]["comparisons"]
    L = ["| model | combined balanced acc. (mean over seeds) [95 % hierarchical CI] | per seed | ROC-AUC | "
         "against `convsnn` (Holm, TOST ±2) |", "|---|---|---|---:|---|"]
    for m, per in s["conditions"].items():
        pr = s["probes"].get(m, {}).get("ordered")
        ci = f"{pr['estimate']:.3f} [{pr['ci95'][0]:.3f}, {pr['ci95'][1]:.3f}]" if pr else \
            f"{per['combined']['balanced_accuracy']['mean']:.3f}"
        seeds = ", ".join(f"{v:.3f}" for v in pr["per_seed"]) if pr else "–"
        c = prim.get(m)
        v = "–" if c is None else f"{c['verdict']}: {_pt(c['estimate'])} [{_pt(c['ci95'][0])}, {_pt(c['ci95'][1])}] points"
        L.append(f"| `{m}` | {ci} | {seeds} | {per['combined']['roc_auc']['mean']:.3f} | {v} |")
    L += ["", "Probes against the ordered clips (combined balanced accuracy, paired, Holm across the probes):", "",
          "| model | " + " | ".join(f"`{p}`" for p in ("reversed", "shuffled", "middle_repeated", "neutral")) + " |",
          "|---|" + "---|" * 4]
    for m, comp in s["probes"].items():
        cells = []
        for p in ("reversed", "shuffled", "middle_repeated", "neutral"):
            r = comp["against_ordered"][p]
            cells.append(f"{r['verdict']} {_pt(r['estimate'])} [{_pt(r['ci95'][0])}, {_pt(r['ci95'][1])}]")
        L.append(f"| `{m}` | " + " | ".join(cells) + " |")
    ceil = s.get("ceilings") or {}
    if ceil:
        L += ["", "Box ceilings of the data (grouped-CV logistic regression on the ground-truth boxes, all clips):", "",
              "| split | clips | majority | position | displacement | both |", "|---|---:|---:|---:|---:|---:|"]
        for split, r in ceil.items():
            L.append(f"| {SPLIT.get(split, split)} | {r['n']} | {r['majority']:.3f} | " + " | ".join(
                f"{r[c]['accuracy']:.3f} ({r[c]['balanced_accuracy']:.3f})" for c in ("position", "displacement", "both"))
                + " |")
    L += ["", f"{s['n_done']} of {s['n_trials']} trials, seeds {', '.join(map(str, s['seeds']))}; every trial tested on "
          f"the same fixed test set. Verdicts: better / worse / equivalent (TOST within ±2 points) / inconclusive, "
          f"Holm-adjusted; intervals: hierarchical bootstrap over seeds, then test sequences."]
    return "\n".join(L)


def _m(v):
    return "–" if v is None else f"{v / 1e6:.2f} M"


def preset_table(name):
    """A recognition preset's summary (benchmarks/sweep-NAME-summary.json): each condition's combined
    balanced accuracy over seeds (hierarchical bootstrap), its primary-endpoint verdict against the
    baseline, per-domain recall and the operations and energy estimate per clip."""
    s = load(f"sweep-{name}-summary.json")
    prim, base = s["primary"], s["baseline"]
    L = ["| condition | combined balanced acc. (mean over seeds) [95 % hierarchical CI] | against "
         f"`{base}` (Holm, TOST ±2) | recall: " + " / ".join(SPLIT[d].split(", ")[1] for d in DOMAINS)
         + " | effective ACs / clip | effective MACs / clip | fp32 µJ / clip | a clip without events: ACs / MACs | "
         "conv2's input non-zero: border ring / inside |", "|---|---|---|---|---:|---:|---:|---:|---:|"]
    for c, per in s["conditions"].items():
        lv = prim["levels"].get(c)
        level = f"{lv['estimate']:.3f} [{lv['ci95'][0]:.3f}, {lv['ci95'][1]:.3f}]" if lv else "–"
        r = prim["comparisons"].get(c)
        v = "–" if r is None or r.get("estimate") is None else (
            f"{r['verdict']}: {_pt(r['estimate'])} [{_pt(r['ci95'][0])}, {_pt(r['ci95'][1])}] points, "
            f"p = {r['p_holm']:.2g}" + ("" if r["paired"] else " (unpaired: other test clips)"))
        recall = " / ".join(f"{per[d]['recall']['mean']:.3f}" for d in DOMAINS)
        op = s["operations"].get(c, {})
        mean = lambda k: (op.get(k) or {}).get("mean")  # noqa: E731
        uj = mean("energy_uj_per_clip")
        ring, inner = mean("lif1_ring_rate"), mean("lif1_inner_rate")
        L.append(f"| `{c}` | {level} | {v} | {recall} | {_m(mean('effective_acs_per_clip'))} | "
                 f"{_m(mean('effective_macs_per_clip'))} | {'–' if uj is None else f'{uj:.1f}'} | "
                 f"{_m(mean('no_event_acs_per_clip'))} / {_m(mean('no_event_macs_per_clip'))} | "
                 + ("–" if ring is None else f"{ring:.3f} / {inner:.3f}") + " |")
    L += ["", f"{s['n_done']} of {s['n_trials']} trials, seeds {', '.join(map(str, s['seeds']))}; every trial tested on "
          "the same fixed test set. Verdicts: better / worse / equivalent (TOST within ±2 points) / inconclusive, "
          "Holm-adjusted across the conditions; intervals: hierarchical bootstrap over seeds, then test sequences. "
          "Recall and operations: means over seeds (descriptive)."]
    return "\n".join(L)


TABLES = {"benchmarks": benchmarks_table, "convert": convert_table, "baselines": lambda: preset_table("baselines"),
          "intent": intent_table, "ablation": lambda: preset_table("ablation")}
BLOCK = re.compile(r"(<!-- generated: (\w+) \(docs/make_results.py\) -->\n).*?(<!-- end generated -->)", re.S)


def render(text):
    """`text` with every generated block rewritten from the JSON (a block ends at the first end mark)."""
    return BLOCK.sub(lambda m: m.group(1) + TABLES[m.group(2)]() + "\n" + m.group(3), text)


def main(argv):
    text = RESULTS.read_text()
    new = render(text)
    if "--check" in argv:
        if new != text:
            print(f"{RESULTS}: tables differ from benchmarks/*.json; run docs/make_results.py", file=sys.stderr)
            return 1
        return 0
    RESULTS.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
