"""Tonic's event arrays <-> pedsnn's (`EVENT_DTYPE`).

Tonic (`tonic.io.events_struct`) holds x, y as int16, t as int64 microseconds and p as bool
(False = OFF, True = ON); pedsnn holds t as float64 seconds and p as -1/+1. Tonic is not needed
here (the dtype is written out), only by the tests that check against it.

Frame boundaries: pedsnn's renderers (`render.to_polarity_counts`, `render.to_source_frames`)
count an event in the interval (t_{i-1}, t_i]; Tonic's time slicers (`tonic.slicers.SliceByTime`,
`tonic.transforms.ToFrame(time_window=...)`) take [start, start + window). On whole-µs times the
two agree when Tonic's start is pedsnn's t_{i-1} + 1 µs: (a, b] = [a + 1, b + 1) on integers.
"""

import numpy as np

from ..errors import PedsnnError
from .emulate import EVENT_DTYPE

TONIC_DTYPE = np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "?")])


def to_tonic(events):
    """pedsnn events -> Tonic's structured array (t rounded to whole µs, p True for ON)."""
    events = np.asarray(events)
    if not {"t", "x", "y", "p"} <= set(events.dtype.names or ()):
        raise PedsnnError(f"to_tonic: expected pedsnn events (fields t, x, y, p), got {events.dtype}")
    if len(events) and max(int(events["x"].max()), int(events["y"].max())) > 32767:
        raise PedsnnError("to_tonic: Tonic's int16 coordinates end at 32767")
    out = np.empty(len(events), TONIC_DTYPE)
    out["x"], out["y"] = events["x"], events["y"]
    out["t"] = np.rint(np.asarray(events["t"], np.float64) * 1e6)
    out["p"] = np.asarray(events["p"]) > 0
    return out


def from_tonic(array):
    """Tonic's structured array (t in µs; p bool, 0/1 or -1/+1) -> pedsnn events (EVENT_DTYPE)."""
    array = np.asarray(array)
    if not {"t", "x", "y", "p"} <= set(array.dtype.names or ()):
        raise PedsnnError(f"from_tonic: expected fields x, y, t, p, got {array.dtype}")
    p = array["p"].astype(np.int64)
    if len(p) and not np.all((p == 0) | (p == 1) | (p == -1)):
        raise PedsnnError("from_tonic: polarities must be 0/1 (or -1/+1)")
    out = np.empty(len(array), EVENT_DTYPE)
    out["t"] = array["t"].astype(np.float64) / 1e6
    out["x"], out["y"] = array["x"], array["y"]
    out["p"] = np.where(p > 0, 1, -1)
    return out
