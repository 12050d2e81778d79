"""`pedsnn convert`: RGB video / frame folder / JAAD root -> DVS events and DVS-PedX-layout frames.

Per sequence, `OUT/<name>/` holds `events.h5` (v2e layout), one SOURCE frame per inter-frame
interval at the emulation size, named `{N}-{Y}.png` (labelled) or `{N}.png` (unlabelled), N the
index of the source frame that closes the interval, and `manifest.json` (every parameter, the
emulator version, counts). A sequence folder is built under a temporary name and renamed when
complete, so a folder with a manifest is always a whole sequence; a re-run skips those (a killed
conversion resumes) and refuses one made with other parameters unless `--overwrite`.

    pedsnn convert clip.mp4 out/                      # out/clip/{events.h5, 1.png, 2.png, ...}
    pedsnn convert frames/ out/ --fps 30 --labels labels.csv     # out/frames/{N}-{Y}.png
    pedsnn convert /data/JAAD out/jaad --workers 4 --empty-filter  # JAAD_clips/ + annotations/

Timestamps are t_i = i / fps (SPEC §2). Each sequence gets its own emulator seed derived from
`--seed` and its name, so results do not depend on the order or the number of workers.
"""

import hashlib
import inspect
import json
import os
import re
import shutil
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import PedsnnError

MANIFEST = "manifest.json"
FORMAT = "pedsnn-convert/1"
EMULATOR_PARAMS = (
    "pos_thres",
    "neg_thres",
    "sigma_thres",
    "cutoff_hz",
    "leak_rate_hz",
    "shot_noise_rate_hz",
    "refractory_period_s",
)
RGB_SIZE = 64  # --keep-rgb: the RGB frames at the size training reads (data/rgb.py)
JAAD_FPS = 30000 / 1001  # 29.97: what the JAAD clips declare; used for `images/` without --fps
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


# ---------------------------------------------------------------------------------------------
# one sequence


def emulator_version() -> str:
    from . import __version__
    from .events import emulate

    return str(getattr(emulate, "__version__", None) or getattr(emulate, "VERSION", None) or __version__)


def resolve_emulator_params(params=None) -> dict:
    """Every EventEmulator parameter, defaults filled in from its signature, as plain floats."""
    from .events.emulate import EventEmulator

    sig = inspect.signature(EventEmulator)
    params = dict(params or {})
    unknown = sorted(set(params) - set(EMULATOR_PARAMS))
    if unknown:
        raise PedsnnError(f"unknown emulator parameter(s) {', '.join(unknown)}; known: {', '.join(EMULATOR_PARAMS)}")
    out = {}
    for k in EMULATOR_PARAMS:
        v = params.get(k)
        v = sig.parameters[k].default if v is None else v
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            raise PedsnnError(f"emulator parameter {k}: expected a number, got {v!r}") from None
    EventEmulator(1, 1, **out, seed=0)  # the emulator's own checks (PedsnnError), before any work
    return out


def _labels_array(labels):
    """uint8 [n] with 0/1 (255 = no label) from an array / list / {frame: label} dict, or None."""
    if labels is None:
        return None
    if isinstance(labels, dict):
        n = max(labels) + 1 if labels else 0
        arr = np.full(n, 255, np.uint8)
        for k, v in labels.items():
            arr[int(k)] = v
        labels = arr
    arr = np.asarray(labels)
    if arr.ndim != 1 or not np.isin(arr, (0, 1, 255)).all():
        raise PedsnnError("labels must be one 0/1 value per source frame")
    return arr.astype(np.uint8)


def labels_digest(labels):
    if labels is None:
        return None
    return {"n": int(len(labels)), "n_crossing": int((labels == 1).sum()), "sha1": hashlib.sha1(labels.tobytes()).hexdigest()}


def sequence_params(fps, size, emulator_params=None, seed=None, empty_filter=False, keep_rgb=False, labels=None, extra=None):
    """Everything that determines a sequence's output: a re-run with equal params is skipped."""
    params = {
        "fps": float(fps),
        "size": None if size is None else [int(size[0]), int(size[1])],
        "emulator": resolve_emulator_params(emulator_params),
        "emulator_version": emulator_version(),
        "seed": None if seed is None else int(seed),
        "empty_filter": bool(empty_filter),
        "keep_rgb": keep_rgb if keep_rgb == "dvs" else bool(keep_rgb),
        "labels": labels_digest(_labels_array(labels)),
        **(extra or {}),
    }
    return json.loads(json.dumps(params))  # what a manifest will read back (lists, not tuples)


def default_size(width, height):
    """Half the input (the paper: 1920x1080 -> 960x540)."""
    return max(1, width // 2), max(1, height // 2)


class EventWriter:
    """`events.h5` written while it grows, so a long 960x540 clip (~10^5 events per frame) never
    holds all its events in memory: the first block goes through `io.write_h5` (v2e's layout with
    resizable datasets), later blocks are appended to the same datasets in the same row format."""

    def __init__(self, path, attrs=None, block_events=2_000_000):
        self.path, self.attrs, self.block_events = Path(path), attrs, block_events
        self.buffer, self.n_buffered, self.started = [], 0, False
        self.n_events = self.n_on = 0

    def add(self, events):
        if len(events):
            self.buffer.append(events)
            self.n_buffered += len(events)
            self.n_events += len(events)
            self.n_on += int((events["p"] > 0).sum())
            if self.n_buffered >= self.block_events:
                self._flush()

    def _flush(self, frame_idx=None):
        from .events.emulate import empty_events
        from .events.io import append_h5, write_h5

        events = np.concatenate(self.buffer) if self.buffer else empty_events()
        self.buffer, self.n_buffered = [], 0
        if self.started:
            append_h5(self.path, events, frame_idx=frame_idx)
        else:  # the common case: everything in one write_h5
            write_h5(self.path, events, frame_idx=frame_idx, attrs=self.attrs)
            self.started = True

    def close(self, frame_idx=None):
        self._flush(frame_idx)


def convert_sequence(
    frames,
    fps,
    out_dir,
    labels=None,
    size=None,
    emulator_params=None,
    seed=None,
    empty_filter=False,
    keep_rgb=False,
    *,
    extra_params=None,
    input_info=None,
    progress=None,
) -> dict:
    """Emulate one sequence and write `out_dir/` atomically (see the module docstring).

    `frames`: BGR uint8 images, or `(index, image)` pairs with increasing source indices (a
    FrameSource yields those; a gap is a skipped corrupt frame). `labels`: one 0/1 per source
    frame (array or {frame: label}); DVS frame N takes label[N]. `size`: (W, H) of the
    emulation, default half the input. `keep_rgb`: True writes every source frame at the
    emulation size as `rgb/rgb_{i:06d}.jpg` (the embedded dataset); "dvs" (`--keep-rgb`) writes
    the source frame of each DVS frame at 64x64 as `rgb/<the DVS frame's name>`. Both are what
    `input: rgb` reads. Returns the manifest (a dict).
    """
    import cv2

    from . import __version__
    from .events.emulate import EventEmulator, preprocess
    from .events.render import is_empty_frame, to_source_frames
    from .events.sources import check_fps

    out_dir = Path(out_dir)
    fps = check_fps(fps, out_dir)
    labels = _labels_array(labels)
    params = sequence_params(fps, size, emulator_params, seed, empty_filter, keep_rgb, labels, extra_params)
    emu_params = params["emulator"]
    if keep_rgb not in (False, True, "dvs"):
        raise ValueError(f"keep_rgb: False, True or 'dvs', got {keep_rgb!r}")
    keep_rgb = keep_rgb if keep_rgb == "dvs" else bool(keep_rgb)
    started = time.perf_counter()
    n_read = n_written = n_empty = n_crossing = 0
    first_size = emu = t_prev = i_prev = None
    counts, frame_numbers = [], []
    what = (input_info or {}).get("path", out_dir)

    with atomic_path(out_dir) as tmp:
        tmp.mkdir()
        if keep_rgb:
            (tmp / "rgb").mkdir()
        for k, item in enumerate(frames):
            i, frame = item if isinstance(item, tuple) else (k, item)
            frame = _as_bgr(frame, what, i)
            h, w = frame.shape[:2]
            if first_size is None:
                first_size = (w, h)
                W, H = size or default_size(w, h)
                params["size"] = [W, H]
                emu = EventEmulator(W, H, **emu_params, seed=seed)
                attrs = {"fps": fps, "width": W, "height": H, "seed": seed,
                         "emulator": emu_params, "source": str(what)}
                writer = EventWriter(tmp / "events.h5", attrs=attrs)
            elif (w, h) != first_size:
                raise PedsnnError(f"{what}: frame {i} is {w}x{h}, earlier frames are {first_size[0]}x{first_size[1]}")
            if i_prev is not None and i <= i_prev:
                raise PedsnnError(f"{what}: frame index {i} after {i_prev}: timestamps must increase")
            t = i / fps
            events = emu.generate_events(preprocess(frame, W, H), t)
            n_read += 1
            if keep_rgb is True:
                cv2.imwrite(str(tmp / "rgb" / f"rgb_{i:06d}.jpg"), cv2.resize(frame, (W, H), interpolation=cv2.INTER_AREA))
            if t_prev is not None:
                writer.add(events)
                counts.append(len(events))
                dvs = to_source_frames(events, np.array([t_prev, t]), W, H)[0]
                if empty_filter and is_empty_frame(dvs):
                    n_empty += 1
                else:
                    name = f"{i}.png"
                    if labels is not None:
                        y = int(labels[i]) if i < len(labels) else 255
                        if y == 255:
                            raise PedsnnError(f"{what}: no label for frame {i} (labels cover frames 0..{len(labels) - 1})")
                        name = f"{i}-{y}.png"
                        n_crossing += y
                    if not cv2.imwrite(str(tmp / name), dvs):
                        raise PedsnnError(f"{out_dir}: cannot write {name}")
                    if keep_rgb == "dvs":  # source frame N beside DVS frame N, at the training size
                        rgb = cv2.resize(frame, (RGB_SIZE, RGB_SIZE), interpolation=cv2.INTER_AREA)
                        if not cv2.imwrite(str(tmp / "rgb" / name), rgb):
                            raise PedsnnError(f"{out_dir}: cannot write rgb/{name}")
                    frame_numbers.append(i)
                    n_written += 1
            t_prev, i_prev = t, i
            if progress is not None:
                progress.update(1)
        if n_read < 2:
            raise PedsnnError(f"{what}: needs at least 2 readable frames, got {n_read}")

        # v2e's frame_idx: per frame read, the number of events up to and including it
        writer.close(frame_idx=np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]))
        seconds = time.perf_counter() - started
        skipped = list(getattr(frames, "skipped", []))
        manifest = {
            "format": FORMAT,
            "finished": True,
            "name": out_dir.name,
            "input": input_info or {},
            "params": params,
            "emulator": {
                "class": "pedsnn.events.emulate.EventEmulator",
                "version": params["emulator_version"],
                "params": getattr(emu, "params", None),  # all of them, e.g. model and timestamp precision
            },
            "pedsnn_version": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "counts": {
                "source_frames": n_read,
                "corrupt_skipped": len(skipped),
                "corrupt_skipped_frames": skipped,
                "dvs_frames": n_written,
                "empty_removed": n_empty,
                "crossing_frames": n_crossing if labels is not None else None,
                "events": writer.n_events,
                "on_events": writer.n_on,
                "off_events": writer.n_events - writer.n_on,
                "first_frame": frame_numbers[0] if frame_numbers else None,
                "last_frame": frame_numbers[-1] if frame_numbers else None,
            },
            "seconds": round(seconds, 3),
            "frames_per_second": round(n_read / seconds, 2) if seconds > 0 else None,
            "threads": {"cv2": cv2.getNumThreads(), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS")},
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
    return manifest


def _as_bgr(frame, what, i):
    import cv2

    frame = np.asarray(frame)
    if frame.dtype != np.uint8:
        raise PedsnnError(f"{what}: frame {i} is {frame.dtype}, expected uint8")
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise PedsnnError(f"{what}: frame {i} has shape {frame.shape}, expected HxWx3 BGR")
    return frame


def read_manifest(seq_dir):
    """The manifest of a finished sequence folder, or None when there is none."""
    path = Path(seq_dir) / MANIFEST
    try:
        m = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise PedsnnError(f"{path}: unreadable manifest ({e}); use --overwrite to convert again") from None
    return m if isinstance(m, dict) and m.get("finished") else None


# ---------------------------------------------------------------------------------------------
# inputs -> sequence jobs


def parse_size(text):
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise PedsnnError(f"--size: expected WxH with positive integers (e.g. 960x540), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def read_labels_csv(path) -> dict:
    """`frame,label` lines (a header line is allowed) -> {frame: 0/1}."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise PedsnnError(f"{path}: cannot read labels CSV ({e.strerror or e})") from None
    out, first = {}, True
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if first and not fields[0].lstrip("-").isdigit():
            first = False
            continue  # header
        first = False
        if len(fields) != 2 or not fields[0].isdigit() or fields[1] not in ("0", "1"):
            raise PedsnnError(f"{path}:{n}: expected 'frame,label' with frame >= 0 and label 0 or 1, got {line!r}")
        if int(fields[0]) in out:
            raise PedsnnError(f"{path}:{n}: frame {fields[0]} labelled twice")
        out[int(fields[0])] = int(fields[1])
    if not out:
        raise PedsnnError(f"{path}: no 'frame,label' rows")
    return out


def sequence_seed(seed, name):
    """A per-sequence seed from the run seed and the sequence name: independent of order and workers."""
    if seed is None:
        return None
    return int(np.random.SeedSequence([int(seed), zlib.crc32(name.encode())]).generate_state(1)[0])


def is_jaad_root(path):
    path = Path(path)
    return path.is_dir() and any((path / d).is_dir() for d in ("annotations", "JAAD_clips"))


def _jaad_videos(root):
    """{vid: clip path or images folder} of a JAAD root (JAAD_clips/ preferred over images/)."""
    from .events.sources import is_video_file

    clips, images = root / "JAAD_clips", root / "images"
    if clips.is_dir():
        found = {p.stem: p for p in sorted(clips.iterdir()) if p.is_file() and is_video_file(p) and p.name[0] != "."}
        where = clips
    elif images.is_dir():
        found = {p.name: p for p in sorted(images.iterdir()) if p.is_dir() and p.name[0] != "."}
        where = images
    else:
        raise PedsnnError(f"{root}: a JAAD root needs JAAD_clips/video_XXXX.mp4 or images/video_XXXX/ beside annotations/")
    if not (root / "annotations").is_dir():
        raise PedsnnError(f"{root}: JAAD root without annotations/ (the labels come from annotations/video_XXXX.xml)")
    if not found:
        raise PedsnnError(f"{where}: no JAAD videos in it")
    return found


def plan_jobs(args):
    """(jobs, notes): a job (dict) per sequence of the input, with its output folder and the
    parameters a finished one must have been made with; notes for the user."""
    from .data import jaad
    from .events.sources import FolderSource, is_video_file, list_frame_files, open_source

    inp = Path(args.input)
    out = Path(args.output)
    if not inp.exists():
        raise PedsnnError(f"{inp}: no such video file, frame folder or JAAD root")
    size = parse_size(args.size) if args.size else None
    common = dict(fps=args.fps, on_corrupt=args.on_corrupt, max_frames=args.max_frames)
    entries = []  # (name, source, labels, labels_info)
    notes = []

    if is_jaad_root(inp):
        if args.labels:
            raise PedsnnError("--labels: a JAAD root takes its labels from annotations/; leave --labels out")
        for vid, path in _jaad_videos(inp).items():
            xml = inp / "annotations" / f"{vid}.xml"
            if not xml.is_file():
                raise PedsnnError(f"{path}: no annotation {xml} for this JAAD video (annotations do not match the clips)")
            ann = jaad.read_video_annotation(xml)
            if path.is_dir():
                src = FolderSource(path, args.fps or JAAD_FPS, args.on_corrupt, args.max_frames)
            else:
                src = open_source(path, **common)
            if src.n_frames != ann.n_frames:
                raise PedsnnError(
                    f"{path}: {src.n_frames} frames, but {xml} annotates {ann.n_frames} "
                    "(annotations do not match the clips)"
                )
            info = {"source": str(xml.resolve()), "weather": ann.weather, "time_of_day": ann.time_of_day}
            entries.append((vid, src, ann.labels, info))
        n_ann = len(list((inp / "annotations").glob("video_*.xml")))
        if n_ann > len(entries):
            notes.append(f"{inp}: {n_ann - len(entries)} annotated video(s) have no clip here (not converted)")
    elif inp.is_dir() and not list_frame_files(inp) and any(is_video_file(p) for p in inp.iterdir()):
        if args.labels:
            raise PedsnnError("--labels: one labels CSV cannot label a folder of several videos")
        for p in sorted(inp.iterdir()):
            if p.is_file() and is_video_file(p):
                entries.append((p.stem, open_source(p, **common), None, None))
    else:
        if inp.is_dir() and not list_frame_files(inp):
            raise PedsnnError(f"{inp}: neither a JAAD root (annotations/ + JAAD_clips/ or images/), nor a folder of frames or videos")
        src = open_source(inp, **common)
        labels = None
        if args.labels:
            labels = read_labels_csv(args.labels)
        entries.append((src.name, src, labels, {"source": str(Path(args.labels).resolve())} if args.labels else None))

    names = [e[0] for e in entries]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PedsnnError(f"{inp}: several inputs would write the same sequence folder: {', '.join(dup)}")
    emulator_params = {k: getattr(args, k) for k in EMULATOR_PARAMS}
    jobs = []
    for name, src, labels, labels_info in entries:
        seq_size = size or default_size(src.width, src.height)
        seed = sequence_seed(args.seed, name)
        extra = {"max_frames": src.max_frames, "on_corrupt": src.on_corrupt}
        params = sequence_params(src.fps, seq_size, emulator_params, seed, args.empty_filter, "dvs" if args.keep_rgb else False, labels, extra)
        jobs.append(
            dict(
                name=name,
                source=src,
                labels=labels,
                labels_info=labels_info,
                size=seq_size,
                seed=seed,
                emulator_params=emulator_params,
                empty_filter=args.empty_filter,
                keep_rgb="dvs" if args.keep_rgb else False,
                out_dir=out / name,
                params=params,
                run_seed=args.seed,
            )
        )
    return jobs, notes


def remove_stale_temps(out_dir):
    """Temporary folders a killed run left beside `out_dir` (`.NAME.tmp-PID`, see atomic_path)."""
    for p in out_dir.parent.glob(f".{out_dir.name}.tmp-*"):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def _differences(a, b, prefix=""):
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} -> {vb!r}")
    return out


def job_state(job, overwrite):
    """'done' (finished with these parameters), 'todo', or a PedsnnError for a conflict."""
    out_dir = job["out_dir"]
    manifest = read_manifest(out_dir) if not overwrite else None
    if manifest is not None:
        if manifest.get("params") == job["params"]:
            return "done"
        diff = _differences(manifest.get("params", {}), job["params"])
        raise PedsnnError(
            f"{out_dir}: holds a finished conversion with other parameters ({'; '.join(diff[:4])}); "
            "use --overwrite to replace it"
        )
    if not overwrite and out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise PedsnnError(f"{out_dir}: exists and is not a finished pedsnn conversion; use --overwrite to replace it")
    return "todo"


def run_job(job, progress=None):
    src = job["source"]
    remove_stale_temps(job["out_dir"])
    info = src.info()
    info["run_seed"] = job["run_seed"]  # the sequence's seed derives from it and the name
    if job["labels_info"]:
        info["labels"] = job["labels_info"]
    return convert_sequence(
        src,
        src.fps,
        job["out_dir"],
        labels=job["labels"],
        size=job["size"],
        emulator_params=job["emulator_params"],
        seed=job["seed"],
        empty_filter=job["empty_filter"],
        keep_rgb=job["keep_rgb"],
        extra_params={"max_frames": src.max_frames, "on_corrupt": src.on_corrupt},
        input_info=info,
        progress=progress,
    )


def _worker_init():
    # one thread per worker process: N workers use N cores, not N x cores
    import cv2

    cv2.setNumThreads(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _worker_run(job):
    try:
        return job["name"], run_job(job), None
    except PedsnnError as e:
        return job["name"], None, str(e)


def run_jobs(jobs, workers=1, show_progress=None):
    """Convert `jobs` (in order with one worker, in parallel processes otherwise); yields
    (name, manifest) as each finishes; the first failure stops the run (finished ones stay)."""
    from tqdm import tqdm

    if workers <= 1 or len(jobs) <= 1:
        total = sum(j["source"].n_expected or 0 for j in jobs) or None
        with tqdm(total=total, unit="frame", desc="convert", disable=show_progress is False or None) as bar:
            for job in jobs:
                bar.set_postfix_str(job["name"])
                yield job["name"], run_job(job, progress=bar)
        return

    import multiprocessing as mp

    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: "1" for k in THREAD_ENV})  # inherited by the spawned workers
    try:
        pool = mp.get_context("spawn").Pool(min(workers, len(jobs)), initializer=_worker_init)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    try:
        with tqdm(total=len(jobs), unit="seq", desc="convert", disable=show_progress is False or None) as bar:
            for name, manifest, error in pool.imap_unordered(_worker_run, jobs):
                if error:
                    raise PedsnnError(error)
                bar.update(1)
                yield name, manifest
        pool.close()
    finally:
        pool.terminate()
        pool.join()


# ---------------------------------------------------------------------------------------------
# CLI


def add_arguments(p):
    p.description = (
        "Convert an RGB video (anything OpenCV reads, GIF included), a folder of frames, a folder of "
        "videos, or a JAAD root (annotations/ + JAAD_clips/video_XXXX.mp4 or images/video_XXXX/) into "
        "DVS events (OUT/<name>/events.h5) and DVS-PedX frames (OUT/<name>/{N}-{Y}.png, or {N}.png "
        "without labels). A re-run skips finished sequences."
    )
    p.add_argument("input", help="video file, frame folder, folder of videos, or JAAD root")
    p.add_argument("output", help="output root: one sequence folder per video")
    p.add_argument("--fps", type=float, help="frame rate (required for frame folders; overrides a video's own)")
    p.add_argument("--size", help="emulation and output size WxH (default: half the input, e.g. 960x540 for JAAD)")
    p.add_argument("--labels", help="CSV of frame,label (0/1) for a single video or frame folder")
    from .events.emulate import EventEmulator

    defaults = inspect.signature(EventEmulator).parameters
    g = p.add_argument_group("emulator (defaults: the paper's = v2e's values)")
    for k in EMULATOR_PARAMS:
        g.add_argument(f"--{k.replace('_', '-')}", dest=k, type=float, metavar="V", help=f"default {defaults[k].default:g}")
    p.add_argument("--seed", type=int, default=0, help="emulator seed; each sequence derives its own from it (default 0)")
    p.add_argument("--empty-filter", action="store_true", help="drop near-empty DVS frames (SPEC §2, JAAD)")
    p.add_argument("--keep-rgb", action="store_true", help="also write each DVS frame's RGB source frame at 64x64 as <name>/rgb/{N}-{Y}.png (input: rgb)")
    p.add_argument("--on-corrupt", choices=("stop", "skip"), default="stop", help="a frame that cannot be decoded: stop (default) or leave it out")
    p.add_argument("--max-frames", type=int, help="convert only the first N frames of each video")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes, one thread each (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace finished sequences, also ones made with other parameters")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args):
    from tqdm import tqdm

    if args.workers < 1:
        raise PedsnnError(f"--workers: must be >= 1, got {args.workers}")
    if args.fps is not None:
        from .events.sources import check_fps

        check_fps(args.fps, "--fps")
    jobs, notes = plan_jobs(args)
    for note in notes:
        tqdm.write(note)
    states = [job_state(j, args.overwrite) for j in jobs]
    todo = [j for j, s in zip(jobs, states) if s == "todo"]
    n_done = len(jobs) - len(todo)
    if n_done:
        tqdm.write(f"{n_done} of {len(jobs)} sequences already converted with these parameters: skipped")
    started = time.perf_counter()
    frames = events = 0
    for name, m in run_jobs(todo, args.workers, show_progress=not args.no_progress):
        c = m["counts"]
        frames += c["source_frames"]
        events += c["events"]
        tqdm.write(f"{name}: {c['source_frames']} frames -> {c['dvs_frames']} DVS frames, {c['events']} events")
    seconds = time.perf_counter() - started
    rate = f", {frames / seconds:.1f} frames/s" if todo and seconds > 0 else ""
    print(f"converted {len(todo)} sequence(s), skipped {n_done}: {frames} frames, {events} events{rate} -> {args.output}")
    return 0
