"""pedsnn <-> Tonic event arrays, and pedsnn's frame intervals (t_{i-1}, t_i] against Tonic's slicing."""

import numpy as np
import pytest

from pedsnn.events import EVENT_DTYPE, render
from pedsnn.events.tonic import TONIC_DTYPE, from_tonic, to_tonic

tonic = pytest.importorskip("tonic")
pytest.importorskip("faery")


def test_dtype_is_tonics_and_round_trip_is_exact(camera_recording):
    assert TONIC_DTYPE == np.dtype(tonic.io.events_struct)
    tev = to_tonic(camera_recording)
    assert tev.dtype == TONIC_DTYPE
    assert tev["t"].min() == 913_716_224 and tev["t"].max() == 913_812_095
    assert tev["p"].sum() == (camera_recording["p"] > 0).sum()
    assert np.array_equal(from_tonic(tev), camera_recording)
    # Tonic datasets with integer 0/1 polarities come in too
    other = np.zeros(2, [("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "<i8")])
    other["t"], other["p"] = [5, 7], [0, 1]
    assert from_tonic(other)["p"].tolist() == [-1, 1] and from_tonic(other).dtype == EVENT_DTYPE


@pytest.mark.slow  # ~10.6 s: 96 full-sensor count frames, twice
def test_tonic_time_slices_count_what_pedsnns_renderer_counts(camera_recording):
    """pedsnn counts (t_{i-1}, t_i]; Tonic slices [start, start + window): on whole µs they agree
    with Tonic's start = t_{i-1} + 1 µs. Both at 1 ms frames over the whole real camera_recording."""
    tev = to_tonic(camera_recording)
    window, n = 1000, 96
    a = int(tev["t"][0]) - 1  # t_0 just before the first event, so every event is counted
    to_frame = tonic.transforms.ToFrame(sensor_size=(640, 480, 2), time_window=window,
                                        start_time=a + 1, end_time=a + 1 + n * window)
    tonic_counts = to_frame(tev)
    assert tonic_counts.shape == (n, 2, 480, 640)
    # the renderer on times relative to t_0 (there float32(t_i) lies within ns of t_i, off the µs grid)
    rel = camera_recording.copy()
    rel["t"] = (tev["t"] - a) / 1e6
    ours = render.to_polarity_counts(rel, np.arange(n + 1) * window / 1e6, 640, 480)
    assert ours.sum() == len(camera_recording)  # all 521,252 events, none lost at a boundary
    assert np.array_equal(ours.astype(np.int64), tonic_counts.astype(np.int64))
    # boundaries matter: events sit exactly on some t_i (whole ms after t_0)
    on_edge = ((tev["t"] - a) % window == 0).sum()
    assert on_edge > 0
