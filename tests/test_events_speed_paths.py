"""The fast conversion paths give the same results: background event writer, decode prefetch,
the emulator's noise thread; and `pedsnn bench convert`'s JSON shape."""

import h5py
import numpy as np
import pytest
from helpers import make_emulator

from pedsnn.errors import PedsnnError
from pedsnn.events import EVENT_DTYPE, read_h5, write_h5
from pedsnn.events.io import EventFileWriter
from pedsnn.events.sources import prefetch


def blocks(n_blocks=6, n=5000, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_blocks):
        e = np.empty(n + k, EVENT_DTYPE)
        e["t"] = np.sort(rng.uniform(k, k + 1, n + k))
        e["x"], e["y"], e["p"] = rng.integers(0, 960, n + k), rng.integers(0, 540, n + k), rng.choice([-1, 1], n + k)
        out.append(e)
    return out


def test_background_writer_file_equals_write_h5_and_opens_with_plain_h5py(tmp_path):
    bl = blocks()
    w = EventFileWriter(tmp_path / "e.h5", attrs={"fps": 10.0, "emulator": {"a": 1}}, chunk_rows=1024)
    for b in bl:
        w.add(b)
    assert not (tmp_path / "e.h5").exists()  # only complete files appear
    w.close(frame_idx=[0, 3, 7])
    ev = np.concatenate(bl)
    write_h5(tmp_path / "ref.h5", ev, frame_idx=[0, 3, 7])
    back, fi = read_h5(tmp_path / "e.h5", with_frame_idx=True)
    assert np.array_equal(back, ev) and fi.tolist() == [0, 3, 7]
    assert (w.n_events, w.n_on) == (len(ev), int((ev["p"] > 0).sum()))
    with h5py.File(tmp_path / "e.h5") as f, h5py.File(tmp_path / "ref.h5") as g:
        # built-in filters only: plain gzip (no shuffle) on the column chunks and on the times
        assert f["events"].compression == "gzip" and f["events"].chunks == (1024, 1) and not f["events"].shuffle
        assert f["events_t"].compression == "gzip" and not f["events_t"].shuffle
        assert np.array_equal(f["events"][()], g["events"][()])
        assert np.array_equal(f["events"][1000:1100], g["events"][1000:1100])  # chunk boundaries
        assert f.attrs["fps"] == 10.0 and f.attrs["emulator"] == '{"a": 1}'


def test_background_writer_blosc_round_trips(tmp_path):
    pytest.importorskip("hdf5plugin")
    bl = blocks(3)
    w = EventFileWriter(tmp_path / "e.h5", codec="blosc")
    for b in bl:
        w.add(b)
    w.close()
    assert np.array_equal(read_h5(tmp_path / "e.h5"), np.concatenate(bl))


def test_background_writer_reports_bad_events_and_leaves_no_file(tmp_path):
    with pytest.raises(PedsnnError, match="codec"):
        EventFileWriter(tmp_path / "e.h5", codec="zip")
    with pytest.raises(PedsnnError, match="e.h5: gzip level 4 is not one of ISA-L's levels 0-3"):
        EventFileWriter(tmp_path / "e.h5", level=4)
    bad = blocks(1)[0]
    bad["p"][3] = 0
    w = EventFileWriter(tmp_path / "e.h5")
    w.add(bad)
    with pytest.raises(PedsnnError, match="polarities"):
        w.close()
    assert list(tmp_path.iterdir()) == []


def test_prefetch_yields_the_same_items_and_passes_errors_on():
    def items():
        yield from range(5)
        raise PedsnnError("frame 5 cannot be decoded")

    got = []
    with pytest.raises(PedsnnError, match="frame 5"):
        for x in prefetch(items()):
            got.append(x)
    assert got == list(range(5))
    assert list(prefetch(iter(range(100)), depth=3)) == list(range(100))


@pytest.mark.parametrize("kw", [{}, {"shot_noise_rate_hz": 5.0}, {"refractory_period_s": 0.01, "shot_noise_rate_hz": 1.0}])
def test_noise_thread_gives_the_same_events(kw):
    rng = np.random.default_rng(1)
    frames = [rng.uniform(0, 255, (36, 64)).astype(np.float32) for _ in range(8)]
    a, b = make_emulator(64, 36, seed=4, **kw), make_emulator(64, 36, seed=4, threads=2, **kw)
    for i, f in enumerate(frames):
        assert np.array_equal(a.generate_events(f, i / 30), b.generate_events(f, i / 30))
    with pytest.raises(PedsnnError, match="threads"):
        make_emulator(64, 36, threads=3)


@pytest.mark.slow
def test_bench_convert_reports_baseline_and_pedsnn_side_by_side(monkeypatch):
    from pedsnn.bench import convert as bench_convert

    if not bench_convert.VIDEO.is_file():
        pytest.skip("benchmark video not found")
    monkeypatch.setattr(bench_convert, "IN_SIZE", (192, 108))
    monkeypatch.setattr(bench_convert, "OUT_SIZE", (96, 54))
    out = bench_convert.bench_convert(quick=True, n_frames=6, workers=(1,))["convert"]
    run = out["runs"][0]
    assert run["workers"] == 1 and run["frames"] == 6 and run["baseline_fps"] > 0 and run["pedsnn_fps"] > 0
    assert len(run["pedsnn_fps_rounds"]) == out["rounds"] == 1 and min(out["host_gflops_1thread"].values()) > 0
    assert set(run["baseline_stage_share"]) == {"decode", "resize", "emulate", "render", "png", "events_h5"}
    assert abs(sum(run["baseline_stage_share"].values()) - 1) < 0.01 and run["pedsnn_jaad_minutes"] > 0
    assert set(run["pedsnn_stage_share"]) == set(run["baseline_stage_share"])
    assert run["pedsnn_stage_seconds"]["events_h5"] > 0  # the writer thread's CPU time
    assert any(o["codec"] == "gzip1+shuffle" and o["plain_h5py"] for o in out["h5_codecs"]["options"])
    assert {o["codec"] for o in out["h5_codecs"]["options"]} >= {"pedsnn writer, gzip-0", "pedsnn writer, gzip-1"}
    for key in ("jaad_like", "ego_motion"):  # two clips per worker; the event files against their raw bytes
        r = out[key]
        assert r["clips"] == 2 and r["frames"] == 12 and r["pedsnn_fps"] > 0 and 0 < r["events_file_fraction"] < 1
    assert out["ego_motion"]["events_per_pixel_per_frame"] > out["jaad_like"]["events_per_pixel_per_frame"]


def vtest_grey(n=12, size=(160, 90)):
    import cv2

    from pedsnn.bench.emulator import VIDEO
    from pedsnn.events.emulate import preprocess

    if not VIDEO.is_file():
        pytest.skip("vtest.avi not found")
    cap = cv2.VideoCapture(str(VIDEO))
    frames = []
    while len(frames) < n:
        ok, f = cap.read()
        assert ok
        frames.append(preprocess(f, *size))
    cap.release()
    return frames


@pytest.mark.parametrize("kw", [{}, {"shot_noise_rate_hz": 20.0}, {"refractory_period_s": 0.01, "shot_noise_rate_hz": 5.0},
                                {"model": "paper"}, {"timestamps": "float64", "cutoff_hz": 0.0}])
def test_source_frames_from_the_emulator_counts_equal_the_rendered_events(kw):
    from pedsnn.events.render import (
        interval_index,
        source_frame_from_net,
        source_frame_from_sign,
        to_source_frames,
    )

    frames = vtest_grey()
    frames[6] = np.clip(frames[6] * 1.8, 0, 255)  # a flash: many events per pixel, many sub-steps
    emu = make_emulator(160, 90, seed=2, **kw)
    assert emu.generate_events(frames[0], 0.0).size == 0 and emu.net_counts() is None
    for i in range(1, len(frames)):
        t0, t1 = (i - 1) / 10, i / 10
        events = emu.generate_events(frames[i], t1)
        net, bounds = emu.net_counts()
        assert np.all(interval_index(np.array(bounds), np.array([t0, t1])) == 0)  # the counts path is taken
        want = to_source_frames(events, np.array([t0, t1]), 160, 90)[0]
        assert np.array_equal(source_frame_from_net(net), want), f"frame {i}"
        sign, sign_bounds = emu.net_sign()
        assert np.array_equal(source_frame_from_sign(sign), want) and sign_bounds == bounds, f"frame {i}"
        assert np.abs(net).sum() >= abs(int(events["p"].sum())) and len(events) > 0


def test_emulate_frames_renders_what_the_events_give():
    import cv2

    from pedsnn.events.convert import ConvertParams, emulate_frames
    from pedsnn.events.render import to_source_frames

    bgr = [cv2.cvtColor(f.astype(np.uint8), cv2.COLOR_GRAY2BGR) for f in vtest_grey(8, (320, 180))]
    steps = list(emulate_frames(bgr, ConvertParams(10, (160, 90), seed=1), threads=2))
    assert [s.index for s in steps] == list(range(8)) and steps[0].dvs is None
    for s in steps[1:]:
        want = to_source_frames(s.events, np.array([(s.index - 1) / 10, s.index / 10]), 160, 90)[0]
        assert np.array_equal(s.dvs, want)


@pytest.mark.parametrize("sizes", [[0, 5, 1024, 0, 3000, 1], [1023, 1, 1024, 2047], [5000], [1, 1, 1]])
def test_background_writer_keeps_every_event_whatever_the_block_sizes(tmp_path, sizes):
    """Blocks shorter, equal to and longer than a chunk, and straddling chunk edges."""
    rng = np.random.default_rng(len(sizes))
    ev = np.zeros(sum(sizes), EVENT_DTYPE)
    ev["t"] = np.sort(rng.uniform(0, 3, len(ev)))
    ev["x"], ev["y"], ev["p"] = rng.integers(0, 960, len(ev)), rng.integers(0, 540, len(ev)), rng.choice([-1, 1], len(ev))
    w = EventFileWriter(tmp_path / "e.h5", chunk_rows=1024)
    for lo, hi in zip(np.cumsum([0] + sizes[:-1]), np.cumsum(sizes)):
        w.add(ev[lo:hi])
    w.close()
    assert np.array_equal(read_h5(tmp_path / "e.h5"), ev)
    with h5py.File(tmp_path / "e.h5") as f:
        assert f["events"].shape == (len(ev), 4)


def test_grey_png_of_a_source_frame_decodes_to_the_frame_in_every_reader(tmp_path):
    import cv2
    from PIL import Image

    from pedsnn.events.sequence import encode_grey_png, write_frame

    rng = np.random.default_rng(0)
    frame = rng.choice(np.array([0, 127, 255], np.uint8), (54, 96), p=[0.05, 0.9, 0.05])
    frame[:, 40:] = 127  # long runs, as a SOURCE frame has
    odd = rng.integers(0, 256, (7, 3), dtype=np.uint8)  # any 2-D uint8 image, odd sizes too
    for img in (frame, odd, frame[:1, :1]):
        png = encode_grey_png(img)
        assert np.array_equal(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED), img)
        (tmp_path / "f.png").write_bytes(png)
        with Image.open(tmp_path / "f.png") as im:
            assert im.mode == "L" and np.array_equal(np.asarray(im), img)
    assert write_frame(tmp_path, 3, frame, 1) == "3-1.png"
    assert np.array_equal(cv2.imread(str(tmp_path / "3-1.png"), cv2.IMREAD_UNCHANGED), frame)
    with pytest.raises(PedsnnError, match="2-D uint8"):
        encode_grey_png(np.zeros((0, 4), np.uint8))
