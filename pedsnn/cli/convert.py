"""`pedsnn convert INPUT OUT`: RGB video / frame folder / JAAD root -> DVS events and frames
(pedsnn.run.convert)."""

import argparse
import dataclasses

from ..errors import require
from ..events.convert import EVENTS_FORMATS, parse_size
from ..events.emulate import MODELS, EmulatorParams
from ..run.convert import ConvertRequest, convert, read_video_list

EMULATOR_FLOATS = [f.name for f in dataclasses.fields(EmulatorParams) if f.name != "model"]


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
    g = p.add_argument_group("emulator (defaults: the paper's = v2e's values)")
    for k in EMULATOR_FLOATS:
        g.add_argument(f"--{k.replace('_', '-')}", dest=k, type=float, metavar="V", help=f"default {getattr(EmulatorParams(), k):g}")
    g.add_argument("--emulator-model", choices=MODELS, default="v2e",
                   help="v2e (default: what v2e computes) or paper (the paper's literal formulas, for ablations)")
    p.add_argument("--seed", type=int, default=0, help="emulator seed; each sequence derives its own from it (default 0)")
    p.add_argument("--empty-filter", action=argparse.BooleanOptionalAction, default=None,
                   help="drop near-empty DVS frames (docs/emulator.md#empty-filter); default: on for a JAAD "
                        "root (the paper's pipeline), off for other inputs")
    p.add_argument("--events-format", choices=EVENTS_FORMATS, default="h5",
                   help="the event file: h5 (default: v2e's layout, events.h5), aedat4 (iniVation DV), evt3 "
                        "(Prophesee Metavision, events.raw) or npz")
    p.add_argument("--keep-rgb", action="store_true", help="also write the RGB source frame of each DVS frame at 64x64 as <name>/rgb/{N}-{Y}.png (input: rgb)")
    p.add_argument("--on-corrupt", choices=("stop", "skip"), default="stop", help="a frame that cannot be decoded: stop (default) or leave it out")
    p.add_argument("--videos", metavar="LIST", help="JAAD root: convert only these videos, e.g. video_0001,video_0002, "
                   "or a file with one id per line such as split_ids/default/test.txt (a later run without "
                   "--videos converts the rest and skips these)")
    p.add_argument("--max-frames", type=int, help="convert only the first N frames of each video (all videos)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes, one thread each (default 1)")
    p.add_argument("--events-codec", choices=("gzip", "blosc"), default="gzip",
                   help="events.h5 compression: gzip (default; plain h5py reads it) or blosc (LZ4 with byte "
                        "shuffle; slower to write than gzip here and a little larger; readers need "
                        "`import hdf5plugin`)")
    p.add_argument("--emulator-threads", type=int, choices=(1, 2), default=1,
                   help="2: draw each sequence's noise in a second thread (same events; for fewer sequences than cores)")
    p.add_argument("--ray", action="store_true", help="one Ray task per sequence (a local Ray runtime, or --address)")
    p.add_argument("--address", help="with --ray: join this Ray cluster (inputs and output must be at the same paths there)")
    p.add_argument("--overwrite", action="store_true", help="replace finished sequences, also ones made with other parameters")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def request(args) -> ConvertRequest:
    emulator = EmulatorParams(**{k: getattr(args, k) for k in EMULATOR_FLOATS if getattr(args, k) is not None},
                              model=args.emulator_model)
    return ConvertRequest(fps=args.fps, size=parse_size(args.size) if args.size else None, labels=args.labels,
                          emulator=emulator, seed=args.seed, empty_filter=args.empty_filter, keep_rgb=args.keep_rgb,
                          events_format=args.events_format, on_corrupt=args.on_corrupt, max_frames=args.max_frames,
                          events_codec=args.events_codec, emulator_threads=args.emulator_threads,
                          videos=read_video_list(args.videos) if args.videos else None)


def main(args):
    if args.ray or args.address:
        require("ray", "ray", "pedsnn convert --ray")
    if args.events_codec == "blosc":
        require("hdf5plugin", "blosc", "--events-codec blosc")
    r = convert(args.input, args.output, request(args), workers=args.workers, ray=args.ray, address=args.address,
                overwrite=args.overwrite, progress=not args.no_progress)
    rate = f", {r['frames'] / r['seconds']:.1f} frames/s" if r["converted"] and r["seconds"] > 0 else ""
    print(f"converted {r['converted']} sequence(s), skipped {r['skipped']}: {r['frames']} frames, "
          f"{r['events']} events{rate} -> {args.output}")
    return 0
