"""Shared by several test files: the real data in ../shared/data and a CLI runner."""

from pathlib import Path

import pytest

from pedsnn.cli import main as cli

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def need(path):
    """`path` under SHARED, or skip the test with the reason when that data is absent."""
    if not path.exists():
        pytest.skip(f"shared test data not found: {path}")
    return path


def run_convert(capsys, *argv):
    """`pedsnn convert ARGV --no-progress` in-process -> (exit code, stdout, stderr)."""
    rc = cli(["convert", *map(str, argv), "--no-progress"])
    out = capsys.readouterr()
    return rc, out.out, out.err
