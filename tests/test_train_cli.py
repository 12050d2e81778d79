"""`pedsnn train` / `pedsnn evaluate` on bad input: one line naming the problem, exit 1."""

import pytest

from pedsnn.cli import main as cli


def _err(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_unknown_config_key_in_the_file_is_named(tmp_path, capsys):
    (tmp_path / "c.yaml").write_text("epochs: 2\nlearning_rate: 0.1\n")
    assert cli(["train", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "run")]) == 1
    err = _err(capsys)
    assert "unknown config key 'learning_rate'" in err and "c.yaml" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("args, key", [(["--lr", "fast"], "lr"), (["--epochs", "2.5"], "epochs"),
                                       (["--class-weights", "maybe"], "class_weights"),
                                       (["--protocol", "random"], "protocol")])
def test_ill_typed_override_is_named(tmp_path, capsys, args, key):
    assert cli(["train", "--out", str(tmp_path / "run"), *args]) == 1
    assert f"'{key}'" in _err(capsys)


def test_ill_typed_key_in_the_file_is_named(tmp_path, capsys):
    (tmp_path / "c.yaml").write_text("batch_size: [32]\n")
    assert cli(["train", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "run")]) == 1
    assert "'batch_size'" in _err(capsys)


def test_unknown_option_is_an_argparse_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli(["train", "--out", str(tmp_path), "--learning-rate", "0.1"])
    assert e.value.code == 2 and "--learning-rate" in capsys.readouterr().err


def test_missing_data_root_is_a_one_line_error(tmp_path, capsys):
    assert cli(["train", "--out", str(tmp_path / "run"), "--jaad", str(tmp_path / "nowhere"), "--no-progress"]) == 1
    err = _err(capsys)
    assert "nowhere" in err and len(err.strip().splitlines()) == 1


def test_evaluate_on_a_missing_checkpoint_or_a_file_that_is_none(tmp_path, capsys):
    assert cli(["evaluate", str(tmp_path / "best.pt")]) == 1
    assert "checkpoint not found" in _err(capsys)
    (tmp_path / "best.pt").write_bytes(b"not a checkpoint")
    assert cli(["evaluate", str(tmp_path / "best.pt")]) == 1
    assert "not a pedsnn checkpoint" in _err(capsys)  # bytes that never were a checkpoint are not "damaged"


def test_help_lists_config_overrides(capsys):
    with pytest.raises(SystemExit):
        cli(["train", "--help"])
    out = capsys.readouterr().out
    assert "--resume" in out and "--max-train-clips" in out and "--plateau-patience" in out
