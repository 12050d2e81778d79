"""The RGB frames beside a sequence's DVS frames (`input: rgb`, docs/data.md).

A sequence folder may hold `rgb/` with one RGB frame per DVS frame N, named either like the DVS
frame (`rgb/{N}-{Y}.png`, written by `pedsnn convert --keep-rgb`) or `rgb/rgb_{N:06d}.jpg` (the
embedded dataset, which keeps every rendered source frame). DVS frame N covers the interval
(t_{N-1}, t_N], so its RGB frame is source frame N. The RGB source keeps the DVS frame numbers and
labels, so clips, splits and labels are those of the DVS sequence by construction.
"""

import re
from dataclasses import replace

from ..errors import PedsnnError
from .dvspedx import SequenceSource, parse_frame_name

RGB_DIR = "rgb"
_EMBEDDED = re.compile(r"rgb_(\d+)\.(?:jpg|jpeg|png)", re.IGNORECASE)


def rgb_number(name):
    """Frame number N of an RGB frame file name, or None."""
    m = _EMBEDDED.fullmatch(name)
    if m:
        return int(m.group(1))
    f = parse_frame_name(name)
    return None if f is None else f.number


def rgb_source(src: SequenceSource) -> SequenceSource:
    """`src` with its files replaced by the matching RGB frames (same numbers, labels and id)."""
    folder = src.path / RGB_DIR
    found = {}
    if folder.is_dir():
        for p in sorted(folder.iterdir()):
            n = rgb_number(p.name)
            if n is not None and p.is_file():
                found.setdefault(n, p)
    if not found:
        raise PedsnnError(f"{folder}: no RGB frames for this sequence (input: rgb needs rgb/{{N}}-{{Y}}.png "
                          f"or rgb/rgb_NNNNNN.jpg per DVS frame; `pedsnn convert --keep-rgb` writes them)")
    missing = [int(n) for n in src.numbers if int(n) not in found]
    if missing:
        raise PedsnnError(f"{folder}: no RGB frame for DVS frame(s) {missing[:5]}"
                          + (f" ({len(missing)} of {len(src.numbers)} missing)" if len(missing) > 5 else ""))
    files = [found[int(n)] for n in src.numbers]
    stats = [f.stat() for f in files]
    return replace(src, files=files, sizes=[s.st_size for s in stats], mtimes=[s.st_mtime_ns for s in stats])
