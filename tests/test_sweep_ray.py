"""`pedsnn sweep` on a real local Ray runtime (2 CPUs, one per test session): tiny trials on the
generated dataset of test_train_fixtures; summary, report, resume, failure handling, refusal."""

import json

import pytest
import yaml

pytest.importorskip("ray")

from test_train_fixtures import write_dataset  # noqa: E402

from pedsnn.cli import main as cli  # noqa: E402
from pedsnn.errors import PedsnnError  # noqa: E402
from pedsnn.run import sweep as sweep_mod  # noqa: E402
from pedsnn.run import sweep_run  # noqa: E402
from pedsnn.run import sweep_summary  # noqa: E402

# backend torch: no C++ build inside the Ray workers
TINY = dict(epochs=1, batch_size=8, bootstrap=20, max_train_clips=16, backend="torch")


@pytest.fixture(scope="session")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweepdata")
    write_dataset(root, n_seq=4)
    return root


def write_sweep(path, root, conditions, seeds=(1, 2), baseline="a"):
    base = {"jaad": str(root / "jaad"), "carla_normal": str(root / "carla_normal"),
            "carla_adverse": str(root / "carla_adverse"), "cache_dir": str(root / ".cache"), **TINY}
    path.write_text(yaml.safe_dump({"base": base, "conditions": conditions, "seeds": list(seeds),
                                    "baseline": baseline}))
    return path


def mtimes(folder):
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_sweep_writes_summary_report_and_rerun_retrains_nothing(ray_runtime, data_root, tmp_path):
    spec = write_sweep(tmp_path / "s.yaml", data_root, {"a": {}, "b": {"augment": False}})
    out = tmp_path / "sw"
    doc = sweep_run.run_sweep(sweep_mod.load_sweep(spec), out, progress=False)
    assert doc["n_done"] == 4 and doc["n_failed"] == 0
    for c in ("a", "b"):
        for s in (1, 2):
            run = out / "trials" / c / f"seed-{s}"
            assert (run / "metrics.json").is_file() and (run / "last.pt").is_file()
            assert yaml.safe_load((run / "config.yaml").read_text())["seed"] == s
    summary = json.loads((out / "summary.json").read_text())
    acc = summary["conditions"]["a"]["combined"]["accuracy"]
    assert acc["n"] == 2 and acc["ci95"][0] <= acc["mean"] <= acc["ci95"][1]
    diff = summary["differences"]["b"]["combined"]["accuracy"]
    assert diff["n"] == 2 and diff["seeds"] == [1, 2]
    assert "a" not in summary["differences"]
    assert summary["conditions"]["a"]["jaad"]["recall"]["n"] == 2  # per-domain recall (adverse weather)
    # the primary endpoint from the trials' test_predictions.csv: Holm, TOST verdict, hierarchical interval
    b = summary["primary"]["comparisons"]["b"]
    assert b["paired"] and b["n_seeds"] == 2 and b["ci95"][0] <= b["estimate"] <= b["ci95"][1]
    assert {"p_holm", "p_tost_holm"} <= set(b) and b["verdict"] in ("better", "worse", "equivalent", "inconclusive")
    level = summary["primary"]["levels"]["a"]
    assert level["n_seeds"] == 2 and level["ci95"][0] <= level["estimate"] <= level["ci95"][1]
    report = (out / "report.md").read_text()
    assert "95 % t-interval" in report and "sweep.png" in report and (out / "sweep.png").stat().st_size > 1000

    before = mtimes(out / "trials")
    again = sweep_run.run_sweep(sweep_mod.load_sweep(spec), out, progress=False)
    assert again["n_done"] == 4
    assert mtimes(out / "trials") == before  # nothing retrained, nothing rewritten
    # a trial killed after metrics.json, before its probes and report, is not finished: it is redone
    run = out / "trials" / "a" / "seed-1"
    cfg = sweep_mod.trial_config(sweep_mod.load_sweep(spec), "a", 1, 1)
    assert sweep_mod.trial_finished(run, cfg)
    (run / "report.md").rename(tmp_path / "report.md")
    assert not sweep_mod.trial_finished(run, cfg)
    (tmp_path / "report.md").rename(run / "report.md")
    # and the rerun's summary keeps the durations of the trials it did not train again
    assert [t["seconds"] for t in again["trials"]] == [t["seconds"] for t in doc["trials"]]
    assert all(t["seconds"] > 0 for t in again["trials"])


@pytest.mark.slow
def test_sweep_failing_trial_is_recorded_while_others_finish(ray_runtime, data_root, tmp_path):
    # T=50 > the 21-frame sequences: valid config, fails inside the trial ("no clips")
    spec = write_sweep(tmp_path / "s.yaml", data_root, {"a": {}, "long": {"T": 50}}, seeds=(1,))
    out = tmp_path / "sw"
    doc = sweep_run.run_sweep(sweep_mod.load_sweep(spec), out, max_retries=1, progress=False)
    by = {t["condition"]: t for t in doc["trials"]}
    assert by["a"]["status"] == "done"
    assert by["long"]["status"] == "failed" and by["long"]["attempts"] == 2
    assert "shorter than T=50" in by["long"]["error"] and "\n" not in by["long"]["error"]
    assert "shorter than T=50" in (out / "report.md").read_text()
    assert json.loads((out / "summary.json").read_text())["n_failed"] == 1


def test_sweep_invalid_condition_fails_its_trials_only(ray_runtime, data_root, tmp_path):
    spec = write_sweep(tmp_path / "s.yaml", data_root, {"a": {}, "bad": {"augment_mode": "sometimes"}}, seeds=(1,))
    sweep = sweep_mod.load_sweep(spec)
    sweep["conditions"] = {"bad": sweep["conditions"]["bad"]}
    sweep["baseline"] = "bad"
    doc = sweep_run.run_sweep(sweep, tmp_path / "sw", progress=False)
    assert doc["trials"][0]["status"] == "failed" and "augment_mode" in doc["trials"][0]["error"]


def test_sweep_refuses_changed_sweep_and_unreadable_root(ray_runtime, data_root, tmp_path):
    out = tmp_path / "sw"
    spec = write_sweep(tmp_path / "s.yaml", data_root, {"a": {}}, seeds=(1,))
    sweep_mod.check_out_dir(out, sweep_mod.load_sweep(spec), overwrite=False)
    write_sweep(spec, data_root, {"a": {}, "b": {"augment": False}}, seeds=(1, 2))  # more seeds and conditions
    sweep_mod.check_out_dir(out, sweep_mod.load_sweep(spec), overwrite=False)  # extends it: the folder is reused
    write_sweep(spec, data_root, {"a": {}, "b": {"augment": False}}, seeds=(2,))  # a seed gone: another sweep
    with pytest.raises(PedsnnError, match="holds another sweep .*seeds"):
        sweep_run.run_sweep(sweep_mod.load_sweep(spec), out, progress=False)
    write_sweep(spec, data_root, {"a": {"flip_p": 0.0}, "b": {"augment": False}}, seeds=(1, 2))  # a condition changed
    with pytest.raises(PedsnnError, match="holds another sweep .*conditions"):
        sweep_mod.check_out_dir(out, sweep_mod.load_sweep(spec), overwrite=False)
    sweep_mod.check_out_dir(out, sweep_mod.load_sweep(spec), overwrite=True)  # --overwrite accepts it

    missing = tmp_path / "nowhere"
    bad = sweep_mod.load_sweep(write_sweep(tmp_path / "b.yaml", data_root, {"a": {"jaad": str(missing)}}, seeds=(1,)))
    with pytest.raises(PedsnnError, match=f"{missing}: data root not readable from the Ray workers"):
        sweep_run.run_sweep(bad, tmp_path / "sw2", progress=False)


def test_sweep_file_errors_are_one_line(tmp_path, capsys):
    spec = tmp_path / "s.yaml"
    spec.write_text(yaml.safe_dump({"base": {}, "conditions": {"a": {}}, "seeds": [1], "baseline": "zz"}))
    assert cli(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 1
    assert "'baseline' must name one of the conditions" in capsys.readouterr().err
    spec.write_text(yaml.safe_dump({"base": {"seed": 3}, "conditions": {"a": {}}, "seeds": [1], "baseline": "a"}))
    assert cli(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 1
    assert "'seed' is set by the sweep" in capsys.readouterr().err
    assert cli(["sweep", "--out", str(tmp_path / "o")]) == 1


def test_paired_statistics_match_scipy():
    from scipy import stats

    a, b = [0.8, 0.7, 0.9], [0.75, 0.6, 0.8]
    d = sweep_summary.paired(a, b)
    assert d["n"] == 3 and d["mean"] == pytest.approx((0.05 + 0.1 + 0.1) / 3)
    assert d["p"] == pytest.approx(stats.ttest_rel(a, b).pvalue)
    lo, hi = stats.t.interval(0.95, 2, loc=sum(x - y for x, y in zip(a, b)) / 3,
                              scale=stats.sem([x - y for x, y in zip(a, b)]))
    assert d["ci95"] == pytest.approx([lo, hi])
    assert sweep_summary.describe([0.5])["ci95"] is None


def test_ablation_preset_conditions():
    sw = sweep_mod.preset_sweep("/tmp/x", "ablation")
    assert sw["baseline"] == "paper" and sw["seeds"] == [42, 43, 44, 45, 46] and len(sw["conditions"]) == 7
    cfgs = {c: sweep_mod.trial_config(sw, c, 42, 1) for c in sw["conditions"]}
    assert cfgs["paper"].augment_mode == "clip" and cfgs["frame-aug"].augment_mode == "frame"
    assert not cfgs["no-aug"].augment and not cfgs["no-oversample"].oversample_jaad
    assert not cfgs["no-class-weights"].class_weights and cfgs["paper-protocol"].protocol == "paper"
    assert cfgs["pad-neutral"].pad_mode == "neutral" and cfgs["paper"].pad_mode == "zero"
    assert all(c.protocol == "grouped" for n, c in cfgs.items() if n != "paper-protocol")
