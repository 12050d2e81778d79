"""Re-runs of `pedsnn convert`: finished sequences are skipped (a killed run resumes), other
parameters are refused unless --overwrite, and parallel workers give the sequential result."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
from helpers import SHARED, need, run_convert

from pedsnn.data.dvspedx import discover
from pedsnn.events.io import read_h5

VTEST = SHARED / "video" / "vtest.avi"
REPO = Path(__file__).resolve().parents[1]


def tiny_video(path, n=10, shift=0):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(n):
        f = np.full((48, 64, 3), 50, np.uint8)
        f[10:30, 3 * i + shift : 3 * i + shift + 12] = 220
        w.write(f)
    w.release()
    return path


def videos(folder, n=3):
    folder.mkdir()
    for k in range(n):
        tiny_video(folder / f"clip{k}.avi", shift=k)
    return folder


def mtimes(out):
    return {p.name: (p / "manifest.json").stat().st_mtime_ns for p in out.iterdir() if (p / "manifest.json").exists()}


def test_rerun_skips_finished_and_other_parameters_need_overwrite(tmp_path, capsys):
    src, out = videos(tmp_path / "in", 2), tmp_path / "out"
    assert run_convert(capsys, src, out)[0] == 0
    before = mtimes(out)
    assert sorted(before) == ["clip0", "clip1"]

    rc, stdout, _ = run_convert(capsys, src, out)
    assert rc == 0 and "2 of 2 sequences already converted" in stdout and mtimes(out) == before
    # how the events are written is not what they are: another codec or thread count is still done
    rc, stdout, _ = run_convert(capsys, src, out, "--events-codec", "blosc", "--emulator-threads", "2")
    assert rc == 0 and "2 of 2 sequences already converted" in stdout and mtimes(out) == before

    rc, _, err = run_convert(capsys, src, out, "--pos-thres", "0.3")
    assert rc == 1 and "other parameters" in err and "emulator.pos_thres: 0.15 -> 0.3" in err and "--overwrite" in err
    assert mtimes(out) == before

    rc, _, err = run_convert(capsys, src, out, "--pos-thres", "0.3", "--overwrite")
    assert rc == 0, err
    m = json.loads((out / "clip0" / "manifest.json").read_text())
    assert m["params"]["emulator"]["pos_thres"] == 0.3 and mtimes(out) != before


def test_output_folder_that_is_not_a_conversion_is_not_replaced(tmp_path, capsys):
    src, out = videos(tmp_path / "in", 1), tmp_path / "out"
    (out / "clip0").mkdir(parents=True)
    (out / "clip0" / "mine.txt").write_text("keep me")
    rc, _, err = run_convert(capsys, src, out)
    assert rc == 1 and "clip0: exists and is not a finished pedsnn conversion" in err
    assert (out / "clip0" / "mine.txt").exists()


def test_killed_conversion_resumes_without_redoing_finished_sequences(tmp_path, capsys):
    need(VTEST)
    src = tmp_path / "in"
    src.mkdir()
    tiny_video(src / "a_short.avi")
    for name in ("b_long.avi", "c_long.avi"):  # ~0.5 s each: the kill lands while b is being converted
        (src / name).symlink_to(VTEST)
    out = tmp_path / "out"
    argv = [str(src), str(out), "--size", "192x144", "--max-frames", "150", "--no-progress"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "pedsnn", "convert", *argv], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()  # printed as soon as the first sequence is finished
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, f"not killed: exit {proc.returncode}"  # it was running, not done
    assert first.startswith("a_short:"), first + proc.stderr.read()
    assert (out / "a_short" / "manifest.json").exists()
    assert not (out / "b_long" / "manifest.json").exists(), "the run finished before it was killed"
    assert not (out / "b_long").exists()  # only a temporary `.b_long.tmp-PID`, never a half sequence
    before = mtimes(out)

    rc, stdout, err = run_convert(capsys, *argv[:-1])
    assert rc == 0, err
    assert "1 of 3 sequences already converted" in stdout and "a_short:" not in stdout
    assert mtimes(out)["a_short"] == before["a_short"]
    assert sorted(mtimes(out)) == ["a_short", "b_long", "c_long"]
    assert not [p for p in out.iterdir() if ".tmp-" in p.name]  # the killed run's temporary is gone
    assert [s.n_frames for s in discover(out, "jaad")] == [9, 149, 149]


def test_two_workers_give_the_sequential_result(tmp_path, capsys):
    src = videos(tmp_path / "in", 3)
    assert run_convert(capsys, src, tmp_path / "one")[0] == 0
    rc, stdout, err = run_convert(capsys, src, tmp_path / "two", "--workers", "2")
    assert rc == 0, err
    assert "converted 3 sequence(s)" in stdout
    for k in range(3):
        a, b = (read_h5(tmp_path / d / f"clip{k}" / "events.h5") for d in ("one", "two"))
        assert len(a) > 0 and np.array_equal(a, b)
        m = json.loads((tmp_path / "two" / f"clip{k}" / "manifest.json").read_text())
        assert m["threads"] == {"cv2": 1, "OMP_NUM_THREADS": "1"}  # one thread per worker process
    rc, _, err = run_convert(capsys, src, tmp_path / "bad", "--workers", "0")
    assert rc == 1 and "--workers" in err


def test_a_conversion_begun_with_the_earlier_event_layout_resumes_and_keeps_its_files(tmp_path, capsys):
    """Sequences finished by an earlier version (row chunks, shuffled times) stay as they are and
    read the same; the rest are converted with today's layout, which the manifests record."""
    import h5py

    from pedsnn.events import io
    from pedsnn.events.sequence import read_manifest, write_manifest

    src, out = videos(tmp_path / "in", 2), tmp_path / "out"
    assert run_convert(capsys, src, out)[0] == 0
    old = out / "clip0"
    with h5py.File(old / "events.h5") as f:
        rows, t, fi = f["events"][()], f["events_t"][()], f["frame_idx"][()]
    with h5py.File(old / "events.h5", "w") as f:  # as the earlier writer laid it out
        f.create_dataset("events", data=rows, maxshape=(None, 4), chunks=(16384, 4), compression="gzip")
        f.create_dataset("events_t", data=t, maxshape=(None,), chunks=(16384,), compression="gzip", shuffle=True)
        f.create_dataset("frame_idx", data=fi, compression="gzip")
    m = read_manifest(old)
    m["events_layout"] = {"events_chunks": [16384, 4], "events_filters": "gzip-4", "events_t_chunks": [16384],
                          "events_t_filters": "shuffle+gzip-4", "codec": "gzip"}
    write_manifest(old, m)
    want = read_h5(old / "events.h5")
    old_bytes = (old / "events.h5").read_bytes()
    for p in (out / "clip1").iterdir():  # clip1 not converted yet, as after a kill
        p.unlink()
    (out / "clip1").rmdir()

    rc, stdout, _ = run_convert(capsys, src, out)
    assert rc == 0 and "1 of 2 sequences already converted" in stdout
    assert (old / "events.h5").read_bytes() == old_bytes and read_manifest(old)["events_layout"]["events_chunks"] == [16384, 4]
    assert all(np.array_equal(read_h5(old / "events.h5")[k], want[k]) for k in "txyp")
    assert read_manifest(out / "clip1")["events_layout"] == {**io.LAYOUT, "codec": "gzip"}
    with h5py.File(out / "clip1" / "events.h5") as f:
        assert f["events"].chunks == (io.CHUNK_ROWS, 1) and not f["events_t"].shuffle
