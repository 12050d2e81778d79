"""`pedsnn sweep --preset baselines`: the four models x seeds through the real Ray runtime on a tiny
generated dataset, with operations per clip beside the
accuracy in summary.json (dense MACs, effective MACs and ACs from the trials' energy blocks, never
added), and the energy-vs-accuracy plot in the report."""

import json

import pytest
import torch

pytest.importorskip("ray")

from test_train_fixtures import write_dataset  # noqa: E402

from pedsnn.model.convsnn import ConvSNN  # noqa: E402
from pedsnn.model.macs import dense_macs_per_clip, dense_macs_per_layer  # noqa: E402
from pedsnn.run import sweep as sweep_mod  # noqa: E402
from pedsnn.run import sweep_run  # noqa: E402

TINY = dict(epochs=1, batch_size=8, bootstrap=20, max_train_clips=16, backend="torch")
T = 9
CONV_MACS = 94_358_592  # ConvSNN / ConvANN dense MACs of a 9-frame clip (border-exact)


def test_baselines_preset_conditions():
    sw = sweep_mod.preset_sweep("/tmp/x", "baselines")
    assert sw["baseline"] == "convsnn" and sw["seeds"] == [42, 43, 44, 45, 46]
    assert sw["base"]["test_data"] == "/tmp/x/data-test"  # every trial tested on the same independent set
    cfgs = {c: sweep_mod.trial_config(sw, c, 42, 1) for c in sw["conditions"]}
    assert {c: (cfg.model, cfg.input) for c, cfg in cfgs.items()} == {
        "convsnn": ("convsnn", "dvs"), "convann": ("convann", "dvs"), "rgbcnn": ("rgbcnn", "rgb"),
        "events-logreg": ("events-logreg", "dvs")}
    # the ablation preset's budget and protocol
    assert all(cfg.protocol == "grouped" and cfg.epochs == 8 and cfg.max_train_clips == 1000 for cfg in cfgs.values())


def test_intent_preset_trains_three_models_on_the_intent_data_and_crops_over_five_seeds():
    sw = sweep_mod.preset_sweep("/tmp/x", "intent")
    assert sw["baseline"] == "convsnn" and len(sw["seeds"]) == 5
    cfgs = {c: sweep_mod.trial_config(sw, c, 42, 1) for c in sw["conditions"]}
    assert {c: (cfg.model, cfg.input_crop) for c, cfg in cfgs.items()} == {
        "convsnn": ("convsnn", "whole"), "events-map-logreg": ("events-map-logreg", "whole"),
        "events-logreg": ("events-logreg", "whole"), "convsnn-crop": ("convsnn", "pedestrian"),
        "events-map-logreg-crop": ("events-map-logreg", "pedestrian")}
    assert all(cfg.task == "intent" and cfg.protocol == "grouped" and cfg.jaad == "/tmp/x/data-intent/jaad"
               and cfg.test_data == "/tmp/x/data-intent-test" for cfg in cfgs.values())


def test_dense_macs_count_every_weight_use_of_a_clip():
    layers = dense_macs_per_layer(ConvSNN(backend="torch"), (T, 1, 64, 64))
    assert sum(layers.values()) == CONV_MACS == dense_macs_per_clip(ConvSNN(backend="torch"), (T, 1, 64, 64))
    # conv2 reads lif1's 16x32x32 spikes; a spike touches 32 x its in-bounds windows' count of weights
    # (9 inside the map, 4 or 6 at the border): summed over the map, (3 * 32 - 2)^2 per channel pair
    assert layers["conv2"] == T * 16 * 32 * 94 ** 2
    from pedsnn.model.macs import effective_ops

    # energy.py's effective count of an all-non-zero input is the dense count
    assert layers["conv1"] == T * effective_ops(ConvSNN(backend="torch").conv1, torch.ones(1, 1, 64, 64))
    assert layers["fc1"] == T * 4096 * 256


@pytest.mark.slow
def test_baselines_sweep_puts_operations_beside_accuracy(ray_runtime, tmp_path):
    root = tmp_path / "data"
    write_dataset(root, n_seq=4, rgb=True)
    sw = sweep_mod.preset_sweep(tmp_path / "bl", "baselines")
    sw["base"] = {**{d: str(root / d) for d in ("jaad", "carla_normal", "carla_adverse")},
                  "cache_dir": str(root / ".cache"), **TINY}
    sw["seeds"] = [1, 2]
    out = tmp_path / "bl"
    doc = sweep_run.run_sweep(sw, out, progress=False)
    assert doc["n_done"] == 8 and doc["n_failed"] == 0, doc["trials"]
    assert set(doc["differences"]) == {"convann", "rgbcnn", "events-logreg"}
    assert doc["differences"]["convann"]["combined"]["accuracy"]["seeds"] == [1, 2]

    ops = json.loads((out / "summary.json").read_text())["operations"]
    assert set(ops) == {"convsnn", "convann", "rgbcnn", "events-logreg"}
    for c, op in ops.items():
        assert op["accuracy"] == doc["conditions"][c]["combined"]["accuracy"]
        assert op["energy_uj_per_clip"]["n"] == 2 and "ops_per_clip" not in op
    ann, rgb, lr, snn = ops["convann"], ops["rgbcnn"], ops["events-logreg"], ops["convsnn"]
    assert ann["macs_per_clip"] == snn["macs_per_clip"] == CONV_MACS and ann["effective_acs_per_clip"]["mean"] == 0
    assert 0 < ann["effective_macs_per_clip"]["mean"] <= CONV_MACS and ann["params"] == snn["params"] == 1_073_266
    assert rgb["input"] == "rgb" and rgb["macs_per_clip"] == CONV_MACS + T * 16 * 190 ** 2 * 2
    assert lr["macs_per_clip"] == 2 * T + 8 and lr["params"] == 2 * T + 9
    assert lr["effective_acs_per_clip"] is None and lr["energy_uj_per_clip"]["mean"] == pytest.approx(26 * 4.6e-6)
    # effective ACs per seed: what the trial's spikes triggered (its metrics.json energy block)
    for s in (1, 2):
        energy = json.loads((out / "trials" / "convsnn" / f"seed-{s}" / "metrics.json").read_text())["energy"]
        assert snn["effective_acs_by_seed"][str(s)] == pytest.approx(energy["totals"]["effective_acs"])
    assert snn["effective_acs_per_clip"]["n"] == 2 and snn["effective_acs_per_clip"]["mean"] < CONV_MACS
    # the padding's cost beside it: a clip without events, and lif1's border ring against its inside
    no_event = [json.loads((out / "trials" / "convsnn" / f"seed-{s}" / "metrics.json").read_text())
                ["energy"]["no_event_clip"]["effective_acs"] for s in (1, 2)]
    assert snn["no_event_acs_per_clip"]["mean"] == pytest.approx(sum(no_event) / 2)
    assert 0 <= snn["lif1_ring_rate"]["mean"] <= 1 and snn["lif1_inner_rate"]["n"] == 2

    report = (out / "report.md").read_text()
    assert "## Operations per clip and accuracy" in report and "ops_accuracy.png" in report
    # probes across the seeds: every model on event frames (not rgbcnn), each probe against ordered
    assert set(doc["probes"]) == {"convsnn", "convann", "events-logreg"}
    comp = doc["probes"]["convsnn"]
    assert comp["n_runs"] == 2 and set(comp["against_ordered"]) == {"reversed", "shuffled", "middle_repeated", "neutral"}
    assert all("p_holm" in r and "sentence" in r for r in comp["against_ordered"].values())
    assert doc["ceilings"] is None  # these generated sequences have no boxes
    assert "## What the models use: probes across seeds" in report
    assert "| events-logreg | events-logreg | dvs | 27 | 26 |" in report
    assert (out / "ops_accuracy.png").stat().st_size > 1000
