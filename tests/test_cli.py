import subprocess
import sys

from pedsnn.cli import COMMANDS, main


def test_help_lists_every_subcommand(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)


def test_user_error_is_one_line_and_non_zero():
    r = subprocess.run([sys.executable, "-m", "pedsnn", "train", "--out", "/tmp/x", "--epochs", "zero"],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "epochs" in r.stderr
