"""`pedsnn frames EVENTS OUT --fps 30`: an event-camera recording -> a DVS-PedX sequence folder.

EVENTS is any event file `pedsnn.events.formats` reads (AEDAT4, Prophesee EVT2/2.1/3 `.raw`,
`.dat`, `.es`, CSV, HDF5, NPZ). OUT gets one SOURCE ternary frame per interval
(`render.to_source_frames`: 255 where ON - OFF > 0, 0 where < 0, 127 elsewhere), named `{N}.png`,
or `{N}-{Y}.png` with `--labels` (a `frame,label` CSV as for `pedsnn convert`), plus
`manifest.json`. `--empty-filter` drops near-empty frames with conversion's rule
(`render.is_empty_frame`); numbering is kept, so labels stay aligned.

Intervals: t_i = t_0 + i / fps with t_0 the first event's time; frame N covers (t_{N-1}, t_N],
except that frame 1 also takes the events at t_0 itself ([t_0, t_1]). Events are assigned to
intervals in whole microseconds (camera time is µs), exactly, also hours into a recording; the
renderer then gets each frame's events with its number as time. (`render.interval_index` counts a
time equal to float32(t_i) as t_i, for the emulator's float32 sub-steps; a camera event can sit on
exactly that value, tens of µs after t_i at hundreds of seconds, so absolute camera times in
seconds are not binned there.) The recording is read in chunks, so an hour-long file
need not fit in memory; the folder is written under a temporary name and renamed when complete.
`--crop X,Y,W,H` keeps the events inside the window (coordinates relative to it) before rendering.
"""

import json
import time
from pathlib import Path

import numpy as np

from .errors import PedsnnError
from .events.convert import parse_size

FORMAT = "pedsnn-frames-1"
MANIFEST = "manifest.json"
_BLOCK = 32  # frames rendered per renderer call


def parse_crop(text, width, height):
    """'X,Y,W,H' -> (x, y, w, h), checked to lie inside the width x height sensor."""
    try:
        x, y, w, h = (int(v) for v in str(text).split(","))
    except ValueError:
        raise PedsnnError(f"--crop: expected X,Y,W,H (integers), got {text!r}") from None
    if x < 0 or y < 0 or w < 1 or h < 1 or x + w > width or y + h > height:
        raise PedsnnError(f"--crop {text}: the window must lie inside the {width}x{height} sensor")
    return x, y, w, h


def source_frames(path, fps, sensor_size=None, crop=None, stats=None, chunk=None):
    """Yield (N, uint8 [h, w] SOURCE frame) for N = 1, 2, ... over the recording in `path`.

    `sensor_size`: (width, height) where the file states none; `crop`: (x, y, w, h) or 'X,Y,W,H'; `stats`: a dict that gets the time origin, the geometry
    and the event counts (filled as the frames go); `chunk`: events read at a time.
    """
    from .events import formats, render

    if not fps or not np.isfinite(fps) or fps <= 0:
        raise PedsnnError(f"--fps: must be a positive frame rate, got {fps}")
    path = Path(path)
    width, height = formats.sensor_size(path, sensor_size)
    cx, cy, cw, ch = (0, 0, width, height) if crop is None else (
        parse_crop(crop, width, height) if isinstance(crop, str) else crop)
    step = 1e6 / fps  # µs per frame
    stats = {} if stats is None else stats
    stats.update(sensor=[width, height], crop=[cx, cy, cw, ch], fps=fps, t0_us=None, events=0, on_events=0)
    t0 = None
    t_last = -1
    next_n = 1  # the next frame number to yield
    pending = []  # events (with their frame numbers) of frames not complete yet

    def render_frames(parts, first, last):
        """Frames first..last (inclusive) from the (events, numbers) parts that belong to them."""
        ev = np.concatenate([e for e, _ in parts]) if parts else np.empty(0, pending_dtype)
        nums = np.concatenate([k for _, k in parts]) if parts else np.empty(0, np.int64)
        for lo in range(first, last + 1, _BLOCK):
            hi = min(last, lo + _BLOCK - 1)
            sel = (nums >= lo) & (nums <= hi)
            block = ev[sel].copy()
            block["t"] = nums[sel] - lo + 1  # frame j of the block is the interval (j - 1, j]
            frames = render.to_source_frames(block, np.arange(hi - lo + 2, dtype=np.float64), cw, ch)
            for j, frame in enumerate(frames):
                yield lo + j, frame

    pending_dtype = None
    for chunk in formats.iter_events(path, chunk=chunk or formats.CHUNK, sensor_size=sensor_size):
        if not len(chunk):
            continue
        pending_dtype = chunk.dtype
        t_us = np.rint(chunk["t"] * 1e6).astype(np.int64)
        if t_us[0] < t_last or np.any(np.diff(t_us) < 0):
            k = int(np.flatnonzero(np.diff(np.concatenate([[t_last], t_us])) < 0)[0])
            raise PedsnnError(f"{path}: event {stats['events'] + k} goes back in time "
                              f"(t = {t_us[k]} µs); the frames need events in time order")
        if t0 is None:
            t0 = int(t_us[0])
            stats["t0_us"] = t0
        t_last = int(t_us[-1])
        # frame number N: t0 + (N-1) step < t <= t0 + N step, found exactly on the µs grid
        n_lo, n_hi = int((t_us[0] - t0) // step), int((t_us[-1] - t0) // step) + 2
        edges = t0 + np.arange(n_lo, n_hi + 1) * step
        nums = np.searchsorted(edges, t_us, side="left") + n_lo
        nums = np.maximum(nums, 1)  # the events at t0 belong to frame 1
        stats["events"] += len(chunk)
        stats["on_events"] += int((chunk["p"] > 0).sum())
        keep = (chunk["x"] >= cx) & (chunk["x"] < cx + cw) & (chunk["y"] >= cy) & (chunk["y"] < cy + ch)
        ev = chunk[keep]
        ev["x"] -= cx
        ev["y"] -= cy
        pending.append((ev, nums[keep]))
        n_last = int(nums[-1])
        complete = n_last - 1  # frames before the last event's are complete
        if complete >= next_n:
            done = [(e, k) for e, k in pending]
            yield from render_frames(done, next_n, complete)
            pending = [(e[k > complete], k[k > complete]) for e, k in pending]
            next_n = complete + 1
    if t0 is None:
        raise PedsnnError(f"{path}: no events, no frames to make")
    yield from render_frames(pending, next_n, n_last)


def make_sequence(events_path, out_dir, fps, sensor_size=None, crop=None, empty_filter=False, labels=None):
    """Write the DVS-PedX folder `out_dir` (atomically) for the recording; returns the manifest."""
    import cv2

    from . import __version__
    from .atomic import atomic_path
    from .events.render import is_empty_frame

    out_dir, started = Path(out_dir), time.perf_counter()
    stats = {}
    written = empty = crossing = 0
    numbers = []
    with atomic_path(out_dir) as tmp:
        tmp.mkdir()
        for n, frame in source_frames(events_path, fps, sensor_size, crop, stats):
            if empty_filter and is_empty_frame(frame):
                empty += 1
                continue
            name = f"{n}.png"
            if labels is not None:
                if n not in labels:
                    raise PedsnnError(f"{events_path}: no label for frame {n} in the labels CSV "
                                      f"(it labels frames {min(labels)}..{max(labels)})")
                name = f"{n}-{labels[n]}.png"
                crossing += labels[n]
            if not cv2.imwrite(str(tmp / name), frame):
                raise PedsnnError(f"{out_dir}: cannot write {name}")
            numbers.append(n)
            written += 1
        manifest = {
            "format": FORMAT,
            "finished": True,
            "name": out_dir.name,
            "input": {"path": str(events_path), "kind": "event file"},
            "params": {"fps": fps, "sensor_size": stats["sensor"], "crop": stats["crop"],
                       "empty_filter": bool(empty_filter), "labels": labels is not None,
                       "interval_rule": "frame N = (t0 + (N-1)/fps, t0 + N/fps], frame 1 includes t0"},
            "time_origin": {"t0_us": stats["t0_us"], "note": "absolute camera time of the first event"},
            "pedsnn_version": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "counts": {
                "events": stats["events"], "on_events": stats["on_events"],
                "off_events": stats["events"] - stats["on_events"],
                "dvs_frames": written, "empty_removed": empty,
                "crossing_frames": crossing if labels is not None else None,
                "first_frame": numbers[0] if numbers else None,
                "last_frame": numbers[-1] if numbers else None,
            },
            "seconds": round(time.perf_counter() - started, 3),
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
    return manifest


def add_arguments(p):
    p.description = ("An event-camera recording (AEDAT4, Prophesee .raw EVT2/EVT2.1/EVT3, .dat, .es, CSV "
                     "t,x,y,p, HDF5, NPZ) -> a DVS-PedX sequence folder of SOURCE frames ({N}.png, or "
                     "{N}-{Y}.png with --labels) and manifest.json. Frame N covers (t0 + (N-1)/fps, "
                     "t0 + N/fps], t0 = the first event.")
    p.add_argument("events", help="event file")
    p.add_argument("output", help="the sequence folder to write (replaced with --overwrite)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of the DVS frames (default 30)")
    p.add_argument("--crop", metavar="X,Y,W,H", help="keep only this window of the sensor")
    p.add_argument("--sensor-size", metavar="WxH", help="sensor size where the file does not state one")
    p.add_argument("--empty-filter", action="store_true", help="drop near-empty frames (as pedsnn convert)")
    p.add_argument("--labels", help="CSV of frame,label (0/1): frames are named {N}-{Y}.png")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUTPUT folder")


def main(args):
    out = Path(args.output)
    occupied = any(out.iterdir()) if out.is_dir() else out.exists()
    if occupied and not args.overwrite:
        raise PedsnnError(f"{out}: already exists; pass --overwrite to replace it")
    labels = None
    if args.labels:
        from .convert import read_labels_csv

        labels = read_labels_csv(args.labels)
    size = parse_size(args.sensor_size, "--sensor-size") if args.sensor_size else None
    m = make_sequence(args.events, out, args.fps, size, args.crop, args.empty_filter, labels)
    c = m["counts"]
    print(f"{args.events}: {c['events']} events -> {c['dvs_frames']} DVS frames "
          f"({c['empty_removed']} empty removed) at {args.fps:g} fps, "
          f"{m['params']['crop'][2]}x{m['params']['crop'][3]} -> {out}")
    return 0
