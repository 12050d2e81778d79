"""Camera event files: the real Prophesee recording, round trips of every writable format, geometry rules."""

import numpy as np
import pytest
from helpers import SHARED

from pedsnn.errors import PedsnnError
from pedsnn.events import EVENT_DTYPE, formats, io

pytest.importorskip("faery")

RAW = SHARED / "event_camera" / "evt2_prophesee.raw"  # (decoded once for all tests: conftest's camera_recording)


def test_real_evt2_recording_decodes_as_its_readme_says(camera_recording):
    ev = camera_recording
    assert formats.file_format(RAW) == "evt2"
    assert len(ev) == 521_252
    t_us = np.rint(ev["t"] * 1e6).astype(np.int64)
    assert (t_us.min(), t_us.max()) == (913_716_224, 913_812_095)
    assert round(float((ev["p"] > 0).mean()), 3) == 0.357
    assert set(np.unique(ev["p"]).tolist()) == {-1, 1}
    assert np.all(np.diff(t_us) >= 0)
    # no geometry line in the header: the Gen3 plugin's 640x480, not faery's 1280x720 default
    assert formats.stated_size(RAW) == ((640, 480), "plugin")
    assert formats.sensor_size(RAW) == (640, 480)
    assert int(ev["x"].max()) == 639 and int(ev["y"].max()) == 479


def test_iter_events_streams_fixed_chunks_equal_to_the_whole(camera_recording):
    chunks = list(formats.iter_events(RAW, chunk=100_000))
    assert [len(c) for c in chunks] == [100_000] * 5 + [21_252]
    assert np.array_equal(np.concatenate(chunks), camera_recording)


@pytest.mark.parametrize("fmt", formats.WRITE_FORMATS)
def test_write_read_round_trip_is_exact_in_microseconds(tmp_path, camera_recording, fmt):
    ev = camera_recording[::5]  # ~104k events: both polarities, many µs with several events
    path = tmp_path / f"ev{formats.FORMAT_SUFFIX[fmt]}"
    with formats.FormatWriter(path, fmt, 640, 480) as w:
        w.add(ev[:40_000])
        w.add(ev[40_000:40_000])  # an empty chunk is fine
        w.add(ev[40_000:])
    assert not list(tmp_path.glob(".*tmp*"))  # renamed into place
    assert formats.file_format(path) == fmt
    back = formats.read_events(path, sensor_size=(640, 480) if fmt == "npz" else None)
    assert back.dtype == EVENT_DTYPE and len(back) == len(ev)
    assert np.array_equal(np.rint(back["t"] * 1e6).astype(np.int64), np.rint(ev["t"] * 1e6).astype(np.int64))
    assert np.array_equal(back["t"], ev["t"])  # camera times are whole µs: exact in float64 too
    for k in "xyp":
        assert np.array_equal(back[k], ev[k]), k
    if fmt != "npz":
        assert formats.sensor_size(path) == (640, 480)


def test_write_events_rounds_emulator_times_to_microseconds(tmp_path):
    ev = np.zeros(3, EVENT_DTYPE)
    ev["t"] = [0.1000004, 0.2000006, 0.3]
    ev["x"], ev["y"], ev["p"] = [1, 2, 3], [4, 5, 6], [1, -1, 1]
    formats.write_events(tmp_path / "a.aedat4", ev, width=8, height=8)
    back = formats.read_events(tmp_path / "a.aedat4")
    assert np.rint(back["t"] * 1e6).tolist() == [100000, 200001, 300000]


def test_writer_rejects_bad_events_and_leaves_no_file(tmp_path, camera_recording):
    ev = camera_recording[:1000].copy()
    with pytest.raises(PedsnnError, match="goes back in time"):
        with formats.FormatWriter(tmp_path / "a.raw", "evt3", 640, 480) as w:
            w.add(ev[500:])
            w.add(ev[:500])
    out = ev.copy()
    out["x"][7] = 640
    with pytest.raises(PedsnnError, match="event 7 .*outside the 640x480"):
        formats.write_events(tmp_path / "b.es", out, width=640, height=480)
    with pytest.raises(PedsnnError, match="cannot write event format 'evt2.1'"):
        formats.FormatWriter(tmp_path / "c.raw", "evt2.1", 640, 480)
    assert list(tmp_path.iterdir()) == []


def test_event_outside_the_geometry_names_file_and_event(tmp_path):
    ev = np.zeros(4, EVENT_DTYPE)
    ev["t"] = [0.01, 0.02, 0.03, 0.04]
    ev["x"], ev["y"], ev["p"] = [1, 2, 70, 3], [1, 2, 3, 4], 1
    io.write_h5(tmp_path / "e.h5", ev, attrs={"width": 64, "height": 48})
    with pytest.raises(PedsnnError, match=r"e\.h5: event 2 .*x=70, y=3.* outside the 64x48 sensor"):
        formats.read_events(tmp_path / "e.h5")
    # an override that contradicts the file's own geometry is refused
    with pytest.raises(PedsnnError, match="states a 64x48 sensor"):
        formats.sensor_size(tmp_path / "e.h5", (128, 96))


def test_override_beats_the_plugin_guess_and_is_checked(camera_recording):
    assert formats.sensor_size(RAW, (1280, 720)) == (1280, 720)
    with pytest.raises(PedsnnError, match=r"evt2_prophesee\.raw: event \d+ .*outside the 320x240 sensor"):
        formats.read_events(RAW, sensor_size=(320, 240))


def test_no_geometry_anywhere_falls_back_to_the_bounding_box_with_a_warning(tmp_path):
    ev = np.zeros(2, EVENT_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["p"] = [0.5, 0.6], [9, 3], [2, 19], [1, -1]
    io.write_npz(tmp_path / "e.npz", ev)
    with pytest.warns(UserWarning, match="bounding box of its events, 10x20"):
        assert formats.sensor_size(tmp_path / "e.npz") == (10, 20)
    assert formats.sensor_size(tmp_path / "e.npz", (32, 32)) == (32, 32)


def test_prophesee_header_without_geometry_or_known_plugin(tmp_path, camera_recording):
    """A header with an unknown plugin and no geometry line: override, else bounding box."""
    src = RAW.read_bytes()
    body = src[src.index(b"% evt 2.0\n") + len(b"% evt 2.0\n"):]
    path = tmp_path / "other.raw"
    path.write_bytes(b"% plugin_name hal_plugin_unknown\n% evt 2.0\n" + body)
    assert formats.stated_size(path) == (None, None)
    assert formats.sensor_size(path, (640, 480)) == (640, 480)
    with pytest.warns(UserWarning, match="640x480"):
        assert formats.sensor_size(path) == (640, 480)
    assert np.array_equal(formats.read_events(path, sensor_size=(640, 480)), camera_recording)


def test_user_csv_without_header(tmp_path):
    path = tmp_path / "ev.csv"
    path.write_text("10,1,2,1\n20,3,4,0\n20,5,6,1\n")
    ev = formats.read_events(path, sensor_size=(8, 8))
    assert ev["t"].tolist() == [10e-6, 20e-6, 20e-6]
    assert ev["x"].tolist() == [1, 3, 5] and ev["p"].tolist() == [1, -1, 1]
    path.write_text("t,x,y,p\n10,1,2,1\n20,3,4,0\n20,5,6,1\n")  # a plain header line
    assert np.array_equal(formats.read_events(path, sensor_size=(8, 8)), ev)
    assert formats.stated_size(path) == (None, None)


def test_bad_files_are_one_line_errors(tmp_path):
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(PedsnnError, match="unknown event file suffix"):
        formats.read_events(tmp_path / "x.txt")
    (tmp_path / "x.aedat4").write_bytes(b"not an aedat file at all")
    with pytest.raises(PedsnnError, match=r"x\.aedat4: cannot decode"):
        formats.read_events(tmp_path / "x.aedat4")
    with pytest.raises(PedsnnError, match="no such event file"):
        formats.read_events(tmp_path / "missing.raw")
