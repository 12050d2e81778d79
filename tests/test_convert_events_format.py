"""`pedsnn convert --events-format`: the emulator's events as AEDAT4, EVT3 and NPZ, equal in µs to
the default events.h5, with the same DVS frames; the format is part of what a re-run compares."""

import json

import cv2
import numpy as np
import pytest
from helpers import SHARED, cli, need, run_convert

from pedsnn.events import formats
from pedsnn.events.io import read_h5, read_npz

pytest.importorskip("faery")

VTEST = SHARED / "video" / "vtest.avi"
CLIP = ("--max-frames", 6, "--size", "96x72")


def as_us(events):
    return np.rint(events["t"] * 1e6).astype(np.int64), events["x"], events["y"], events["p"]


@pytest.fixture(scope="module")
def h5_sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("h5")
    assert cli(["convert", str(need(VTEST)), str(out), *map(str, CLIP), "--no-progress"]) == 0
    return out / "vtest"


@pytest.mark.parametrize("fmt, name", [("aedat4", "events.aedat4"), ("evt3", "events.raw"), ("npz", "events.npz")])
def test_each_format_reads_back_equal_to_the_h5_events(tmp_path, capsys, h5_sequence, fmt, name):
    rc, _, err = run_convert(capsys, VTEST, tmp_path, *CLIP, "--events-format", fmt)
    assert rc == 0, err
    seq = tmp_path / "vtest"
    assert sorted(p.name for p in seq.glob("events.*")) == [name]  # no events.h5 beside it
    m = json.loads((seq / "manifest.json").read_text())
    assert m["params"]["events_format"] == fmt and m["events_file"] == name
    ref = read_h5(h5_sequence / "events.h5")
    assert len(ref) == m["counts"]["events"] > 1000
    back = formats.read_events(seq / name, sensor_size=(96, 72) if fmt == "npz" else None)
    for a, b in zip(as_us(back), as_us(ref)):
        assert np.array_equal(a, b)
    if fmt != "npz":
        assert formats.sensor_size(seq / name) == (96, 72)  # the geometry travels in the file
    else:  # NPZ keeps v2e's per-frame event offsets, as events.h5 does
        _, fi = read_npz(seq / name, with_frame_idx=True)
        assert np.array_equal(fi, read_h5(h5_sequence / "events.h5", with_frame_idx=True)[1])
    pngs = sorted(p.name for p in h5_sequence.glob("*.png"))
    assert pngs == sorted(p.name for p in seq.glob("*.png"))
    for n in pngs:  # the DVS frames do not depend on the event file's format
        assert np.array_equal(cv2.imread(str(seq / n), cv2.IMREAD_UNCHANGED),
                              cv2.imread(str(h5_sequence / n), cv2.IMREAD_UNCHANGED))


def test_the_format_is_part_of_what_a_rerun_compares(tmp_path, capsys):
    assert run_convert(capsys, need(VTEST), tmp_path, *CLIP)[0] == 0
    rc, out, _ = run_convert(capsys, VTEST, tmp_path, *CLIP)  # same parameters: skipped
    assert rc == 0 and "skipped 1" in out
    rc, _, err = run_convert(capsys, VTEST, tmp_path, *CLIP, "--events-format", "evt3")
    assert rc == 1 and "events_format: 'h5' -> 'evt3'" in err and "--overwrite" in err
    rc, _, err = run_convert(capsys, VTEST, tmp_path, *CLIP, "--events-format", "evt3", "--overwrite")
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "vtest").glob("events.*")) == ["events.raw"]
    with pytest.raises(SystemExit):  # argparse: not one of the choices
        run_convert(capsys, VTEST, tmp_path, *CLIP, "--events-format", "dat")
