"""`pedsnn bench convert`: end-to-end conversion throughput on real footage, before and after, side by side.

The clip is vtest.avi upscaled to 1920x1080 (written once as mp4v into a temporary folder, as a
JAAD clip is) and converted to 960x540 events + SOURCE frames. Measured in one run:
- "baseline": a synchronous pipeline with the same emulator (its C kernel: the emulator's own
  speed-up is `pedsnn bench emulator`'s) and the rest as it was before: float frames, render by
  binning the events, cv2's default PNG, h5py's gzip-4 events without shuffle in the same thread;
  timed per stage;
- "pedsnn_stage_seconds": today's stages timed the same way, one after the other (uint8 frames,
  frames rendered from the emulator's counts, PNG without filter deflated by ISA-L, the background
  writer, whose thread's CPU time is the `events_h5` stage; FFmpeg's decoding threads count as
  `decode`): where the time goes now;
- "pedsnn": `pedsnn.run.convert.run_jobs` as `pedsnn convert` runs it (frames decoded ahead, events
  compressed by the background writer), with 1 and 2 worker processes (2 workers: 2 clips);
- "h5_codecs": write CPU time, read CPU time and size of the HDF5 options on the clip's events,
  and of `pedsnn convert`'s writer itself ("pedsnn writer, gzip-L|blosc": column chunks laid out
  in C, ISA-L's deflate at level L or Blosc, from the events to the file).
- "jaad_like": `pedsnn convert` as on JAAD, whose 346 videos average 237 frames: 2 clips of that
  length per worker, so the worker processes start once for several clips (as they do once for a
  whole dataset) and the run shows the pipeline's steady rate;
- "ego_motion": the same with a panning camera (a dash cam's motion, 3x the events).
Each timed run is repeated (3 rounds, baseline and pedsnn alternating): the median is the number,
the rounds are beside it (`*_fps_rounds`), and so is the load average, since the host may be
shared. The JAAD projection divides JAAD's 82,032 frames by the frames/s.
"""

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from ..errors import PedsnnError
from ..events.convert import ConvertParams, _source_frame
from ..events.emulate import EventEmulator, empty_events, preprocess
from ..events.io import EventFileWriter, _rows, append_h5, read_h5, write_h5
from ..events.render import to_source_frames
from ..events.sequence import read_manifest, write_frame
from ..events.sources import open_source
from ..run.convert import Job, run_jobs
from .emulator import VIDEO

JAAD_FRAMES, JAAD_VIDEOS = 82_032, 346
IN_SIZE, OUT_SIZE = (1920, 1080), (960, 540)


def loadavg():
    try:
        return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return None


EGO_PAN_PX = 8  # the ego-motion input's camera pan per frame at 1920x1080 (back and forth)


def make_clip(path, n_frames, pan_px=0):
    """vtest.avi upscaled to 1920x1080, the first n_frames, as an mp4v file. `pan_px` > 0: a
    synthetic camera pan instead of vtest's static camera (the frame upscaled 1.25x and a 1920x1080
    window moved `pan_px` per frame, back and forth), so every pixel sees motion as on a dash cam."""
    if not VIDEO.is_file():
        raise PedsnnError(f"{VIDEO}: benchmark video not found (the shared data folder is missing)")
    cap = cv2.VideoCapture(str(VIDEO))
    fps = cap.get(cv2.CAP_PROP_FPS) or 10.0
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, IN_SIZE)
    n = 0
    while n < n_frames:
        ok, frame = cap.read()
        if not ok:
            break
        if pan_px:
            big = cv2.resize(frame, (IN_SIZE[0] * 5 // 4, IN_SIZE[1] * 5 // 4), interpolation=cv2.INTER_LINEAR)
            span = big.shape[1] - IN_SIZE[0]
            x = (n * pan_px) % (2 * span)
            x = x if x <= span else 2 * span - x
            y = (big.shape[0] - IN_SIZE[1]) // 2
            out.write(np.ascontiguousarray(big[y:y + IN_SIZE[1], x:x + IN_SIZE[0]]))
        else:
            out.write(cv2.resize(frame, IN_SIZE, interpolation=cv2.INTER_LINEAR))
        n += 1
    cap.release()
    out.release()
    if n < 2:
        raise PedsnnError(f"{VIDEO}: could not read frames for the benchmark")
    return n


class SyncWriter:
    """The baseline's events.h5: h5py's gzip (level 4, no shuffle) in the caller's thread, in blocks
    of 2M events (the writer `pedsnn convert` used before the background one)."""

    def __init__(self, path, block_events=2_000_000):
        self.path, self.block_events = Path(path), block_events
        self.buffer, self.n_buffered, self.started, self.n_events = [], 0, False, 0

    def add(self, events):
        self.buffer.append(events)
        self.n_buffered += len(events)
        self.n_events += len(events)
        if self.n_buffered >= self.block_events:
            self._flush()

    def _flush(self, frame_idx=None):

        events = np.concatenate(self.buffer) if self.buffer else empty_events()
        self.buffer, self.n_buffered = [], 0
        if self.started:
            append_h5(self.path, events, frame_idx=frame_idx)
        else:
            write_h5(self.path, events, frame_idx=frame_idx)
            self.started = True

    def close(self, frame_idx=None):
        self._flush(frame_idx)


def baseline_sequence(clip, out_dir, seed=0, now=False):
    """The synchronous pipeline, timed per stage: {stage: seconds}, frames, events. now=True: with
    today's parts (see the module docstring)."""

    W, H = OUT_SIZE
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stages = dict.fromkeys(("decode", "resize", "emulate", "render", "png", "events_h5"), 0.0)
    emu = EventEmulator(W, H, seed=seed, kernel="c")
    writer = EventFileWriter(out_dir / "events.h5") if now else SyncWriter(out_dir / "events.h5")
    cpu0, main0 = time.process_time(), time.thread_time()
    src = open_source(clip)
    it, t_prev, n, counts = iter(src), None, 0, []
    clock = time.perf_counter
    start = clock()
    while True:
        t0 = clock()
        item = next(it, None)
        t1 = clock()
        stages["decode"] += t1 - t0
        if item is None:
            break
        i, frame = item
        grey = preprocess(frame, W, H, np.uint8 if now else np.float32)
        t2 = clock()
        events = emu.generate_events(grey, i / src.fps)
        t3 = clock()
        stages["resize"] += t2 - t1
        stages["emulate"] += t3 - t2
        n += 1
        if t_prev is not None:
            writer.add(events)
            counts.append(len(events))
            t4 = clock()
            if now:
                dvs = _source_frame(emu, events, t_prev, i / src.fps)
                t5 = clock()
                write_frame(out_dir, i, dvs)
            else:
                dvs = to_source_frames(events, np.array([t_prev, i / src.fps]), W, H)[0]
                t5 = clock()
                cv2.imwrite(str(out_dir / f"{i}.png"), dvs)
            t6 = clock()
            stages["events_h5"] += t4 - t3
            stages["render"] += t5 - t4
            stages["png"] += t6 - t5
        t_prev = i / src.fps
    t0 = clock()
    writer.close(frame_idx=np.concatenate([[0], np.cumsum(counts)]))
    stages["events_h5"] += clock() - t0
    seconds = clock() - start
    if now:  # the writer's work is its thread's; the other threads' (FFmpeg's frame threads) is decoding
        others = (time.process_time() - cpu0) - (time.thread_time() - main0) - writer.thread_cpu_seconds
        stages["events_h5"] += writer.thread_cpu_seconds
        stages["decode"] += max(0.0, others)
    return {"seconds": seconds, "stages": stages, "frames": n, "events": writer.n_events}


def _baseline_worker(args):
    cv2.setNumThreads(1)
    return baseline_sequence(*args)


def _run_baseline(clips, out_root, workers):
    import multiprocessing as mp

    jobs = [(c, Path(out_root) / f"base{workers}-{k}") for k, c in enumerate(clips)]
    start = time.perf_counter()
    if workers == 1:
        results = [baseline_sequence(*j) for j in jobs]
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            results = pool.map(_baseline_worker, jobs)
    return time.perf_counter() - start, results


def _run_pedsnn(clips, out_root, workers, codec="gzip", emulator_threads=1):
    jobs = []
    for k, clip in enumerate(clips):
        src = open_source(clip)
        jobs.append(Job(f"clip{k}", src, ConvertParams(src.fps, OUT_SIZE, seed=k),
                        Path(out_root) / f"pedsnn{workers}-{codec}-{emulator_threads}" / f"clip{k}",
                        events_codec=codec, emulator_threads=emulator_threads))
    start = time.perf_counter()
    frames = sum(m["counts"]["source_frames"] for _, m in run_jobs(jobs, workers, show_progress=False))
    return time.perf_counter() - start, frames


def h5_codecs(events_path, n_events=2_000_000):
    """Write/read CPU seconds and size (fraction of the raw bytes) of HDF5 options on real events."""
    import h5py


    events = read_h5(events_path)[:n_events]
    rows, t = _rows(events, events_path)
    raw = rows.nbytes + t.nbytes
    options = {f"gzip{lvl}{'+shuffle' if sh else ''}": dict(compression="gzip", compression_opts=lvl, shuffle=sh)
               for lvl in (1, 4, 6) for sh in (False, True)}
    try:
        import hdf5plugin

        options["lz4"] = dict(hdf5plugin.LZ4())
        options["blosc-lz4+shuffle"] = dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
        options["blosc-zstd1+shuffle"] = dict(hdf5plugin.Blosc(cname="zstd", clevel=1, shuffle=hdf5plugin.Blosc.SHUFFLE))
    except ImportError:
        pass
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, kw in options.items():
            for chunk, cols in ((16384, 4), (65536, 4), (16384, 1), (65536, 1)):
                p = Path(tmp) / "c.h5"
                chunk = max(1, min(chunk, len(rows)))  # a tiny clip: one chunk
                c0 = time.process_time()
                with h5py.File(p, "w") as f:
                    f.create_dataset("events", data=rows, chunks=(chunk, cols), **kw)
                    f.create_dataset("events_t", data=t, chunks=(chunk,), **kw)
                w = time.process_time() - c0
                c0 = time.process_time()
                with h5py.File(p, "r") as f:
                    f["events"][()], f["events_t"][()]
                r = time.process_time() - c0
                out.append({"codec": name, "chunks": [chunk, cols], "write_cpu_s_per_1M": round(w / len(rows) * 1e6, 4),
                            "read_cpu_s_per_1M": round(r / len(rows) * 1e6, 4),
                            "size_fraction": round(p.stat().st_size / raw, 4), "plain_h5py": name.startswith("gzip")})
        # the writer `pedsnn convert` uses (its thread's CPU time included), at its levels
        for codec, level in (("gzip", 0), ("gzip", 1), ("gzip", 3), ("blosc", None)):
            if codec == "blosc" and "blosc-lz4+shuffle" not in options:  # hdf5plugin not installed
                continue
            p = Path(tmp) / "w.h5"
            c0 = time.process_time()
            w = EventFileWriter(p, codec=codec, **({"level": level} if level is not None else {}))
            for lo in range(0, len(events), 100_000):  # frame-sized blocks
                w.add(events[lo:lo + 100_000])
            w.close()
            name = f"pedsnn writer, {codec}" + (f"-{level}" if level is not None else "")
            out.append({"codec": name, "chunks": [w.chunk_rows, 1],
                        "write_cpu_s_per_1M": round((time.process_time() - c0) / len(rows) * 1e6, 4),
                        "size_fraction": round(p.stat().st_size / raw, 4), "plain_h5py": codec == "gzip"})
    return {"events": len(rows), "options": out}


def _rounds(run, reps):
    """run(r) -> (seconds, frames) for r = 0..reps-1 -> (median seconds, [seconds of each], frames)."""
    out = [run(r) for r in range(reps)]
    return statistics.median(sec for sec, _ in out), [sec for sec, _ in out], out[0][1]


def _fps(frames, seconds):
    return [round(frames / sec, 2) for sec in seconds]


def bench_convert(quick=False, n_frames=None, workers=(1, 2), reps=None):
    """{"convert": {...}}: baseline and pedsnn frames/s with 1 and 2 workers, stage shares, codecs.
    Every timed run is repeated `reps` times (3; --quick 1), baseline and pedsnn alternating, and the
    median reported beside the rounds: single runs on a shared 2-core host move by 10-15 %."""
    n_frames = n_frames or (30 if quick else 150)
    reps = reps or (1 if quick else 3)
    from .train import host_gflops

    result = {"input": f"{VIDEO.name} upscaled to {IN_SIZE[0]}x{IN_SIZE[1]} (mp4v)", "size": list(OUT_SIZE),
              "frames_per_clip": None, "cpus": os.cpu_count(), "rounds": reps,
              "host_gflops_1thread": {"before": host_gflops()}, "runs": []}
    with tempfile.TemporaryDirectory(prefix="pedsnn-bench-convert-") as tmp:
        clips = [Path(tmp) / f"clip{k}.mp4" for k in range(max(workers))]
        for c in clips:
            result["frames_per_clip"] = make_clip(c, n_frames)

        def pedsnn(use, w, r, key="runs", **kw):  # one round into its own folder, removed after
            out = Path(tmp) / f"{key}-{r}"
            try:
                return _run_pedsnn(use, out, w, **kw)
            finally:
                shutil.rmtree(out, ignore_errors=True)

        for w in workers:
            use = clips[:w]
            la = loadavg()
            base_t, ped_t = [], []
            for r in range(reps):  # alternating, so that a change of the host's load hits both alike
                sec, base = _run_baseline(use, tmp, w)
                base_t.append(sec)
                sec, ped_frames = pedsnn(use, w, r)
                ped_t.append(sec)
            base_s, ped_s = statistics.median(base_t), statistics.median(ped_t)
            frames = sum(b["frames"] for b in base)
            run = {"workers": w, "clips": w, "frames": frames,
                   "baseline_fps": round(frames / base_s, 2), "pedsnn_fps": round(ped_frames / ped_s, 2),
                   "ratio": round(base_s / ped_s, 2),
                   "pedsnn_jaad_minutes": round(JAAD_FRAMES / (ped_frames / ped_s) / 60, 1),
                   "baseline_jaad_minutes": round(JAAD_FRAMES / (frames / base_s) / 60, 1),
                   "baseline_fps_rounds": _fps(frames, base_t), "pedsnn_fps_rounds": _fps(ped_frames, ped_t),
                   "loadavg_before": la, "loadavg_after": loadavg()}
            if w == 1:
                st = base[0]["stages"]
                total = sum(st.values())
                run["baseline_stage_share"] = {k: round(v / total, 3) for k, v in st.items()}
                run["baseline_stage_seconds"] = {k: round(v, 3) for k, v in st.items()}
                run["events_per_frame"] = round(base[0]["events"] / (base[0]["frames"] - 1), 1)
                run["events_per_pixel_per_frame"] = round(run["events_per_frame"] / (OUT_SIZE[0] * OUT_SIZE[1]), 3)
                threads = cv2.getNumThreads()
                cv2.setNumThreads(1)  # as in a worker process: OpenCV's own threads would count as decoding
                try:
                    now = baseline_sequence(use[0], Path(tmp) / "now", now=True)["stages"]
                finally:
                    cv2.setNumThreads(threads)
                total = sum(now.values())
                run["pedsnn_stage_share"] = {k: round(v / total, 3) for k, v in now.items()}
                run["pedsnn_stage_seconds"] = {k: round(v, 3) for k, v in now.items()}
                if not quick:
                    for key, kw in (("pedsnn_emulator_threads2_fps", {"emulator_threads": 2}),
                                    ("pedsnn_blosc_fps", {"codec": "blosc"})):
                        sec, _, frames_v = _rounds(lambda r: pedsnn(use, 1, r, key, **kw), reps)
                        run[key] = round(frames_v / sec, 2)
                    run["loadavg_after_variants"] = loadavg()
            result["runs"].append(run)
        result["h5_codecs"] = h5_codecs(Path(tmp) / "base1-0" / "events.h5", 300_000 if quick else 2_000_000)
        # JAAD's own clip length, 2 clips per worker; then a panning camera (JAAD's dash cam moves)
        w = max(workers)
        jaad_len = n_frames if quick else round(JAAD_FRAMES / JAAD_VIDEOS)
        for key, pan, what in (("jaad_like", 0, f"{VIDEO.name} upscaled to 1920x1080"),
                               ("ego_motion", EGO_PAN_PX, f"{VIDEO.name} upscaled 1.25x, a 1920x1080 window "
                                                          f"panning {EGO_PAN_PX} px per frame")):
            clips = [Path(tmp) / f"{key}{k}.mp4" for k in range(2 * w)]
            for c in clips:
                make_clip(c, jaad_len, pan)
            la = loadavg()
            out = Path(tmp) / key  # the first round's output is kept to count its events and bytes
            sec, rounds, ped_frames = _rounds(lambda r: _run_pedsnn(clips, out, w) if r == 0 else pedsnn(clips, w, r, key),
                                              reps)
            events = sum(read_manifest(d)["counts"]["events"] for d in out.rglob("clip*") if d.is_dir())
            h5_bytes = sum(f.stat().st_size for f in out.rglob("events.h5"))
            shutil.rmtree(out, ignore_errors=True)
            result[key] = {"input": what, "workers": w, "clips": len(clips), "frames_per_clip": jaad_len,
                           "frames": ped_frames, "pedsnn_fps": round(ped_frames / sec, 2),
                           "pedsnn_fps_rounds": _fps(ped_frames, rounds),
                           "pedsnn_jaad_minutes": round(JAAD_FRAMES / (ped_frames / sec) / 60, 1),
                           "events_per_pixel_per_frame": round(events / (ped_frames - len(clips))
                                                               / (OUT_SIZE[0] * OUT_SIZE[1]), 3),
                           # the events.h5 files against their raw bytes (16 per row of `events`, 8 per time)
                           "events_file_fraction": round(h5_bytes / (24 * events), 4),
                           "loadavg_before": la, "loadavg_after": loadavg()}
    result["h5_codecs"]["loadavg"] = loadavg()
    result["host_gflops_1thread"]["after"] = host_gflops()
    return {"convert": result}
