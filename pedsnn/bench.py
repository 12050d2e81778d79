"""`pedsnn bench emulator|train|stream --out FILE.json`: each benchmark writes its own section
and keeps the other sections already in FILE (so one JSON file collects all of them)."""

import json
from pathlib import Path

from .atomic import atomic_path


def add_arguments(p):
    p.add_argument("what", nargs="+", choices=["emulator", "train", "stream"])
    p.add_argument("--out", required=True, help="JSON file (sections are merged into it)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (train/stream)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke test)")


def main(args):
    out = Path(args.out)
    result = json.loads(out.read_text()) if out.exists() else {}
    for what in args.what:
        if what == "emulator":
            from .events.bench import bench_emulator

            result.update(bench_emulator(quick=args.quick))
        else:
            from .model import bench

            result.update(getattr(bench, f"bench_{what}")(device=args.device, quick=args.quick))
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
