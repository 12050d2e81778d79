"""Event files: HDF5 in v2e's layout (read by other tools), and NPZ.

HDF5 (`write_h5` / `read_h5`):
- `events`: N x 4 uint32 rows [t_us, x, y, p] with p in {0 (OFF), 1 (ON)}, gzip: v2e's layout.
  t_us is the time rounded to the nearest microsecond (v2e truncates its float32 seconds x 1e6,
  which loses up to several µs after a few seconds; this does not).
- `events_t` (float64 seconds, written unless exact_t=False): the full-precision times. `read_h5`
  uses it when present, so write -> read gives the emulator's timestamps bit for bit; tools that only
  know v2e's layout ignore it.
- `frame_idx` (optional, uint64): non-decreasing event offsets per frame (v2e stores, per source
  frame, the number of events written up to and including it); stored as given.
- file attributes: `attrs` (numbers and strings as they are, other values as JSON text).
`read_h5` also reads v2e's own files (they have `events`, and `frame`, `frame_ts`, `frame_idx`).

NPZ (`write_npz` / `read_npz`): arrays t (float64 s), x, y (uint16), p (int8, +1/-1), optional
frame_idx. `read_npz` also accepts float32 t and p in {0, 1} (as in v2e_reference's files).
"""

import io
import json
import os
import sys
import time
from pathlib import Path

import h5py
import numpy as np

from ..errors import PedsnnError, require
from ..infra.atomic import atomic_path, write_bytes
from . import kernel
from .emulate import EVENT_DTYPE, has_event_fields

MAX_T_S = (2**32 - 1) / 1e6  # uint32 microseconds: v2e's layout ends at 71.6 minutes


def _check_events(events, path):
    if not has_event_fields(events) or np.ndim(events) != 1:
        raise PedsnnError(f"{path}: events to write must be a 1-D structured array with fields t, x, y, p "
                          f"(pedsnn.events.EVENT_DTYPE), got {getattr(events, 'dtype', type(events))}")
    t = np.asarray(events["t"], np.float64)
    if len(t) and not (np.all(np.isfinite(t)) and t.min() >= 0 and t.max() <= MAX_T_S):
        raise PedsnnError(f"{path}: event times must lie in 0..{MAX_T_S:.0f} s to fit v2e's uint32 microseconds")
    p = np.asarray(events["p"])
    if len(p) and not np.all((p == 1) | (p == -1)):
        raise PedsnnError(f"{path}: event polarities must be +1 or -1")
    return t


def _numeric(a, name, path, integral=False):
    """`a` as a 1-D real array; a foreign file's strings, compounds or NaNs are named, not crashed on."""
    a = np.asarray(a)
    if a.dtype.kind not in "iubf":
        raise PedsnnError(f"{path}: '{name}' holds {a.dtype} values, expected numbers")
    if a.dtype.kind == "f" and len(a) and not np.all(np.isfinite(a)):
        raise PedsnnError(f"{path}: '{name}' holds non-finite values")
    if integral and a.dtype.kind == "f" and len(a) and np.any(a != np.round(a)):
        raise PedsnnError(f"{path}: '{name}' holds non-integer values")
    return a


def _as_events(t, x, y, p01_or_pm1, path):
    t = _numeric(t, "t", path).astype(np.float64)
    x, y = _numeric(x, "x", path, integral=True), _numeric(y, "y", path, integral=True)
    p = _numeric(p01_or_pm1, "p", path, integral=True).astype(np.int64)
    if len(p) and not np.all((p == 0) | (p == 1) | (p == -1)):
        raise PedsnnError(f"{path}: polarities must be 0/1 or -1/+1, found {np.unique(p)[:5].tolist()}")
    if len(p) and (np.any(np.asarray(x) > 65535) or np.any(np.asarray(y) > 65535)
                   or np.any(np.asarray(x) < 0) or np.any(np.asarray(y) < 0)):
        raise PedsnnError(f"{path}: event coordinates must lie in 0..65535")
    ev = np.empty(len(p), EVENT_DTYPE)
    ev["t"], ev["x"], ev["y"] = t, x, y
    ev["p"] = np.where(p > 0, 1, -1)
    return ev


def _frame_idx(fi, n_events, path):
    """A file's frame_idx: 1-D non-decreasing event counts in 0..n_events (int64)."""
    fi = np.asarray(fi)
    if fi.ndim != 1:
        raise PedsnnError(f"{path}: 'frame_idx' has shape {fi.shape}, expected a 1-D array")
    fi = _numeric(fi, "frame_idx", path, integral=True)
    if fi.ndim != 1 or (len(fi) and (fi.min() < 0 or fi.max() > n_events or np.any(np.diff(fi.astype(np.int64)) < 0))):
        raise PedsnnError(f"{path}: 'frame_idx' must be a non-decreasing 1-D array of event counts in 0..{n_events}")
    return fi.astype(np.int64)


def _rows(events, path):
    """v2e's N x 4 uint32 rows [t_us, x, y, p01] and the float64 times."""
    t = _check_events(events, path)
    rows = np.empty((len(events), 4), np.uint32)
    rows[:, 0] = np.rint(t * 1e6)
    rows[:, 1] = events["x"]
    rows[:, 2] = events["y"]
    rows[:, 3] = np.asarray(events["p"]) > 0
    return rows, t


def write_h5(path, events, frame_idx=None, attrs=None, exact_t=True):
    """Write events in v2e's HDF5 layout (atomically). See the module docstring for the datasets."""
    path = Path(path)
    rows, t = _rows(events, path)
    chunk = (max(1, min(len(rows), 16384)), 4)
    # built in memory, then written with a size check: HDF5 writing straight onto a full disk
    # ends in a traceback or a crash, a plain write in one OSError naming the file
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        f.create_dataset("events", data=rows, maxshape=(None, 4), chunks=chunk, compression="gzip")
        if exact_t:
            f.create_dataset("events_t", data=t, maxshape=(None,), chunks=chunk[:1], compression="gzip")
        if frame_idx is not None:
            fi = np.asarray(frame_idx)
            if fi.ndim != 1 or (len(fi) and (fi.min() < 0 or fi.max() > len(events) or np.any(np.diff(fi) < 0))):
                raise PedsnnError(f"{path}: frame_idx must be a non-decreasing 1-D array of event counts "
                                  f"in 0..{len(events)}")
            f.create_dataset("frame_idx", data=fi.astype(np.uint64), compression="gzip")
        for key, value in (attrs or {}).items():
            f.attrs[key] = value if isinstance(value, (str, int, float, bool, np.number)) else json.dumps(value)
    with atomic_path(path) as tmp:
        write_bytes(tmp, buf.getbuffer())


def append_h5(path, events, frame_idx=None):
    """Append events to a file made by `write_h5` (for streams too long to hold in memory);
    `frame_idx`, if given, is written once at the end."""
    path = Path(path)
    rows, t = _rows(events, path)
    with h5py.File(path, "a") as f:
        for name, data in (("events", rows), ("events_t", t)):
            if name in f and len(data):
                ds = f[name]
                ds.resize(ds.shape[0] + len(data), axis=0)
                ds[-len(data):] = data
        if frame_idx is not None:
            f.create_dataset("frame_idx", data=np.asarray(frame_idx, np.uint64), compression="gzip")


def read_h5(path, with_frame_idx=False):
    """Events from a pedsnn or v2e HDF5 file (EVENT_DTYPE); with_frame_idx: (events, frame_idx or None)."""
    path = Path(path)
    if not path.is_file():
        raise PedsnnError(f"{path}: no such event file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise PedsnnError(f"{path}: not a readable HDF5 file ({e})") from None
    try:
        with f:
            events, frame_idx = _read_h5_datasets(f, path)
    except PedsnnError:
        raise
    except (OSError, ValueError, TypeError, KeyError, RuntimeError) as e:  # damaged chunks, odd types
        raise PedsnnError(f"{path}: damaged or foreign HDF5 event file ({type(e).__name__}: {e})") from None
    return (events, frame_idx) if with_frame_idx else events


def _dataset(f, name, path):
    obj = f.get(name)
    if obj is not None and not isinstance(obj, h5py.Dataset):
        raise PedsnnError(f"{path}: '{name}' is not a dataset")
    return obj


BLOSC_FILTER = 32001  # HDF5's registered filter id of Blosc (hdf5plugin provides it)


def _filter_ids(ds):
    plist = ds.id.get_create_plist()
    return {plist.get_filter(i)[0] for i in range(plist.get_nfilters())}


def _read_h5_datasets(f, path):
    ds = _dataset(f, "events", path)
    if ds is None:
        raise PedsnnError(f"{path}: no 'events' dataset (expected v2e's layout: N x 4 [t_us, x, y, p])")
    if BLOSC_FILTER in _filter_ids(ds):  # `pedsnn convert --events-codec blosc`: importing hdf5plugin registers it
        require("hdf5plugin", "blosc", f"reading {path} (Blosc-compressed)")
    if ds.ndim != 2 or ds.shape[1] != 4:
        raise PedsnnError(f"{path}: 'events' has shape {ds.shape}, expected N x 4 [t_us, x, y, p]")
    rows = _numeric(ds[()].reshape(-1), "events", path).reshape(-1, 4)
    t = rows[:, 0].astype(np.float64) / 1e6
    exact = _dataset(f, "events_t", path)
    if exact is not None and exact.shape == (len(rows),):
        t = _numeric(exact[()], "events_t", path)
    if len(rows) and np.any((rows[:, 3] != 0) & (rows[:, 3] != 1)):
        raise PedsnnError(f"{path}: 'events' polarity column must hold 0 or 1")
    events = _as_events(t, rows[:, 1], rows[:, 2], rows[:, 3], path)
    fi = _dataset(f, "frame_idx", path)
    return events, None if fi is None else _frame_idx(fi[()], len(events), path)


def write_npz(path, events, frame_idx=None):
    """Write events as NPZ arrays t, x, y, p (+ frame_idx), compressed, atomically."""
    path = Path(path)
    t = _check_events(events, path)
    arrays = {"t": t, "x": np.asarray(events["x"], np.uint16), "y": np.asarray(events["y"], np.uint16),
              "p": np.asarray(events["p"], np.int8)}
    if frame_idx is not None:
        arrays["frame_idx"] = np.asarray(frame_idx, np.int64)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:  # a file object: savez would append ".npz"
        np.savez_compressed(fh, **arrays)


def read_npz(path, with_frame_idx=False):
    """Events from an NPZ with arrays t, x, y, p (EVENT_DTYPE); with_frame_idx: (events, frame_idx or None)."""
    path = Path(path)
    if not path.is_file():
        raise PedsnnError(f"{path}: no such event file")
    try:
        with np.load(path, allow_pickle=False) as d:
            missing = {"t", "x", "y", "p"} - set(d.files)
            if missing:
                raise PedsnnError(f"{path}: missing arrays {sorted(missing)} (expected t, x, y, p)")
            t, x, y, p = (d[k] for k in ("t", "x", "y", "p"))
            frame_idx = d["frame_idx"] if "frame_idx" in d.files else None
    except PedsnnError:
        raise
    except Exception as e:  # zipfile / pickle / format errors: a bad file, not a bug
        raise PedsnnError(f"{path}: not a readable NPZ event file ({e})") from None
    if not (t.ndim == x.ndim == y.ndim == p.ndim == 1 and len(t) == len(x) == len(y) == len(p)):
        raise PedsnnError(f"{path}: arrays t, x, y, p must be 1-D of equal length")
    events = _as_events(t, x, y, p, path)
    if frame_idx is not None:
        frame_idx = _frame_idx(frame_idx, len(events), path)
    return (events, frame_idx) if with_frame_idx else events


# --- streaming writer ---------------------------------------------------------------------------

# "gzip": `events` in column chunks (CHUNK_ROWS x 1: each chunk one of t_us, x, y, p) and `events_t`
# deflated by Intel's ISA-L (python-isal) at GZIP_LEVEL (its levels are 0-3), no shuffle filter; the
# output is a plain zlib stream, so HDF5's own gzip filter reads it and plain h5py opens the file.
# "blosc": Blosc LZ4 with byte shuffle, and readers need `import hdf5plugin` before h5py decodes it.
# The chunk shape, filters and level were chosen by CPU time and size (docs/benchmarks.md#measured-choices).
EVENT_CODECS = ("gzip", "blosc")
GZIP_LEVEL = 1
CHUNK_ROWS = 65536
LAYOUT = {"events_chunks": [CHUNK_ROWS, 1], "events_filters": f"gzip-{GZIP_LEVEL}",
          "events_t_chunks": [CHUNK_ROWS], "events_t_filters": f"gzip-{GZIP_LEVEL}"}


def column_chunk(events, m, path="events"):
    """(rows, times): m rows of `events` (<= m of them, checked as `_check_events` does) as the HDF5
    chunks hold them before deflate: the 4 column chunks of `events` (t_us, x, y, p one after the
    other, little-endian uint32) and the chunk of `events_t` (little-endian float64), as bytes; the
    edge chunk zero-padded. In one C pass when the emulator's kernel is built (the same bytes)."""
    lib = kernel.load()
    if lib is not None and events.dtype == EVENT_DTYPE and sys.byteorder == "little":
        rows, times = np.empty(16 * m, np.uint8), np.empty(8 * m, np.uint8)
        if lib.column_chunk(np.ascontiguousarray(events), len(events), m, MAX_T_S, rows, times):
            return rows, times
    r, t = _rows(events, path)  # (also where a bad event is named)
    rows, times = np.zeros((4, m), "<u4"), np.zeros(m, "<f8")
    rows[:, : len(r)], times[: len(t)] = r.T, t
    return rows.reshape(-1).view(np.uint8), times.view(np.uint8)


def _bytes(events):
    """A contiguous EVENT_DTYPE array as its N x 13 bytes (a view)."""
    return np.ascontiguousarray(events).view(np.uint8).reshape(len(events), EVENT_DTYPE.itemsize)


def _deflate(data, level=GZIP_LEVEL):
    """One chunk as HDF5's deflate filter stores it: a zlib stream, by ISA-L (a quarter of
    libdeflate's CPU time at level 1 on event columns; it releases the GIL)."""
    from isal import isal_zlib

    return isal_zlib.compress(data, level)


class EventFileWriter:
    """Events appended to a v2e-layout HDF5 file (the same datasets as `write_h5`) by a background
    thread, so the caller (the emulator) never waits for the row conversion or the compression.

    `add(events)` queues a block (a bounded queue: memory stays small on long clips) and returns;
    `close(frame_idx)` waits for the thread, writes `frame_idx`, and re-raises any error the thread
    met; `abort()` stops the thread and leaves no file. `n_events` / `n_on` count what was added. codec: see EVENT_CODECS. The file is built under a
    temporary name beside `path` and renamed by `close` (atomic, like `write_h5`).
    """

    def __init__(self, path, attrs=None, codec="gzip", exact_t=True, chunk_rows=CHUNK_ROWS, queue_blocks=8,
                 level=GZIP_LEVEL):
        import queue
        import threading

        if codec not in EVENT_CODECS:
            raise PedsnnError(f"{path}: unknown events codec {codec!r}; choose one of {', '.join(EVENT_CODECS)}")
        if codec == "blosc":
            require("hdf5plugin", "blosc", "the blosc events codec")
        self.path, self.attrs, self.codec, self.exact_t = Path(path), attrs or {}, codec, exact_t
        self.chunk_rows, self.level = int(chunk_rows), int(level)
        if codec == "gzip" and not 0 <= self.level <= 3:
            raise PedsnnError(f"{path}: gzip level {level} is not one of ISA-L's levels 0-3")
        self.n_events = self.n_on = 0
        self.thread_cpu_seconds = None
        self._tmp = self.path.with_name(f".{self.path.name}.tmp-writer")
        self._queue = queue.Queue(maxsize=queue_blocks)
        self._error = None
        self._carry = np.empty(self.chunk_rows, EVENT_DTYPE)  # events not yet a whole chunk: the first
        self._n_carry = 0                                       # _n_carry of this buffer
        self._file = self._open()
        self._thread = threading.Thread(target=self._work, name="pedsnn-event-writer", daemon=True)
        self._thread.start()

    def _open(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(self._tmp, "w")
        if self.codec == "gzip":  # no shuffle filter (docs/emulator.md#hdf5)
            kw = kw_t = dict(compression="gzip", compression_opts=self.level)
        else:
            hdf5plugin = require("hdf5plugin", "blosc", "the blosc events codec")
            kw = kw_t = dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
        c = self.chunk_rows
        # one column per chunk: each holds one of t, x, y, p, which deflate far better apart
        f.create_dataset("events", shape=(0, 4), dtype=np.uint32, maxshape=(None, 4), chunks=(c, 1), **kw)
        if self.exact_t:
            f.create_dataset("events_t", shape=(0,), dtype=np.float64, maxshape=(None,), chunks=(c,), **kw_t)
        for key, value in self.attrs.items():
            f.attrs[key] = value if isinstance(value, (str, int, float, bool, np.number)) else json.dumps(value)
        self._datasets = [f["events"]] + ([f["events_t"]] if self.exact_t else [])
        return f

    def add(self, events):
        self._raise()
        if len(events):
            self.n_events += len(events)
            self.n_on += int(np.count_nonzero(events["p"] > 0))
            self._queue.put(events)

    def close(self, frame_idx=None):
        """Finish the file and move it into place; the thread's error, if any, is raised here."""
        self._queue.put(None)
        self._thread.join()
        try:
            self._raise()
            self._write(self._carry[:0], final=True)
            if frame_idx is not None:
                fi = np.asarray(frame_idx)
                if fi.ndim != 1 or (len(fi) and (fi.min() < 0 or fi.max() > self.n_events or np.any(np.diff(fi) < 0))):
                    raise PedsnnError(f"{self.path}: frame_idx must be a non-decreasing 1-D array of event counts "
                                      f"in 0..{self.n_events}")
                self._file.create_dataset("frame_idx", data=fi.astype(np.uint64), compression="gzip")
            self._file.close()
            os.replace(self._tmp, self.path)
        finally:
            self._file.close()
            self._tmp.unlink(missing_ok=True)

    def abort(self):
        """Stop without a file (the caller failed): the queued blocks are dropped."""
        self._error = self._error or PedsnnError(f"{self.path}: writing aborted")  # the thread skips the rest
        self._queue.put(None)
        self._thread.join()
        self._file.close()
        self._tmp.unlink(missing_ok=True)

    def _raise(self):
        if self._error is not None:
            raise self._error

    def _work(self):
        while True:
            events = self._queue.get()
            if events is None:
                self.thread_cpu_seconds = time.thread_time()  # the writer's cost (pedsnn bench convert)
                return
            if self._error is None:
                try:
                    if events.dtype != EVENT_DTYPE:  # another caller's field types: one layout to concatenate
                        _check_events(events, self.path)
                        events = _as_events(*(events[k] for k in "txyp"), self.path)
                    # (EVENT_DTYPE blocks are checked as their chunks are laid out)
                    self._write(events)
                except Exception as e:  # kept for the caller; the queue still drains so add() never blocks
                    self._error = e

    def _write(self, events, final=False):
        """Write whole chunks of the carried-over and the new events (all of them when `final`, the
        edge chunk padded); carry the rest. Chunks are slices of the caller's block: only the events
        of a chunk that straddles two blocks are copied, as bytes into one buffer (a structured
        concatenate is an element loop, a fresh array a page fault per 4 KiB)."""
        c, k = self.chunk_rows, self._n_carry
        if k:
            head = min(c - k, len(events))
            _bytes(self._carry)[k:k + head] = _bytes(events[:head])
            self._n_carry, events = k + head, events[head:]
            if self._n_carry == c or final:
                self._write_chunks(self._carry[:self._n_carry])
                self._n_carry = 0
        if self._n_carry == 0:  # (else the new block fit in the carry)
            n = len(events) if final else len(events) // c * c
            if n:
                self._write_chunks(events[:n])
            _bytes(self._carry)[:len(events) - n] = _bytes(events[n:])
            self._n_carry = len(events) - n

    def _write_chunks(self, events):
        """Append `events` (whole chunks, but for the very last write) to the datasets."""
        c, n = self.chunk_rows, len(events)
        datasets = self._datasets
        start = datasets[0].shape[0]  # a multiple of the chunk size until the final write
        for d in datasets:
            d.resize(start + n, axis=0)
        if self.codec != "gzip":
            for d, data in zip(datasets, _rows(events, self.path)):
                d[start:] = data
            return
        ids = [d.id for d in datasets]
        for lo in range(0, n, c):  # laid out and compressed here, stored as is: HDF5's filters are not run
            rows, times = column_chunk(events[lo:lo + c], c, self.path)
            for col in range(4):
                ids[0].write_direct_chunk((start + lo, col), _deflate(rows[4 * c * col:4 * c * (col + 1)], self.level))
            if self.exact_t:
                ids[1].write_direct_chunk((start + lo,), _deflate(times, self.level))
