"""The RGB frames beside a sequence's DVS frames (`input: rgb`, docs/data.md).

A sequence folder may hold `rgb/` with the RGB frame of each DVS frame, named like it
(`rgb/{N}-{Y}.png`, 64x64), as `pedsnn convert --keep-rgb` and `pedsnn synth` write them. DVS
frame N covers the interval (t_{N-1}, t_N], so its RGB frame is source frame N. The RGB source
keeps the DVS frame numbers and labels, so clips, splits and labels are those of the DVS sequence
by construction.
"""

from dataclasses import replace

from ..errors import PedsnnError
from .dvspedx import SequenceSource, parse_frame_name

RGB_DIR = "rgb"


def rgb_source(src: SequenceSource) -> SequenceSource:
    """`src` with its files replaced by the matching RGB frames (same numbers, labels and id)."""
    folder = src.path / RGB_DIR
    found = {}
    if folder.is_dir():
        for p in sorted(folder.iterdir()):
            f = parse_frame_name(p.name)
            if f is not None and p.is_file():
                found.setdefault(f.number, p)
    if not found:
        raise PedsnnError(f"{folder}: no RGB frames for this sequence (input: rgb needs rgb/{{N}}-{{Y}}.png "
                          f"beside each DVS frame; `pedsnn convert --keep-rgb` writes them)")
    missing = [int(n) for n in src.numbers if int(n) not in found]
    if missing:
        raise PedsnnError(f"{folder}: no RGB frame for DVS frame(s) {missing[:5]}"
                          + (f" ({len(missing)} of {len(src.numbers)} missing)" if len(missing) > 5 else ""))
    files = [found[int(n)] for n in src.numbers]
    stats = [f.stat() for f in files]
    return replace(src, files=files, sizes=[s.st_size for s in stats], mtimes=[s.st_mtime_ns for s in stats])
