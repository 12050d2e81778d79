"""`pedsnn evaluate CHECKPOINT` on a trained run: same numbers as the run's own metrics.json."""

import json

import torch

from pedsnn import train as train_mod
from pedsnn.cli import main as cli
from test_train_fixtures import tiny_config, write_dataset


def test_evaluate_cli_reproduces_the_runs_metrics_and_takes_overrides(tmp_path, capsys):
    torch.set_num_threads(1)
    write_dataset(tmp_path / "data")
    run = tmp_path / "run"
    train_mod.train(tiny_config(tmp_path / "data", epochs=1), run, progress=False, log=lambda *a: None)
    own = json.loads((run / "metrics.json").read_text())

    assert cli(["evaluate", str(run / "best.pt"), "--out", str(tmp_path / "ev")]) == 0
    again = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert again == own
    out = capsys.readouterr().out
    assert "combined" in out and "metrics.json" in out

    # data roots / protocol from the command line: the paper protocol's test split leaks
    assert cli(["evaluate", str(run / "best.pt"), "--out", str(tmp_path / "ev2"), "--protocol", "paper"]) == 0
    paper = json.loads((tmp_path / "ev2" / "metrics.json").read_text())
    assert paper["protocol"] == "paper" and paper["leakage"]["test_clips_sharing_frames_with_train"] > 0.5
    assert (tmp_path / "ev2" / "split_manifest.json").is_file()

    # an unknown override key through the CLI is an argparse error; an ill-typed one names the key
    assert cli(["evaluate", str(run / "best.pt"), "--bootstrap", "many"]) == 1
    assert "'bootstrap'" in capsys.readouterr().err
