"""The one writer of DVS-PedX sequence folders, used by `pedsnn convert`, `pedsnn synth` and
`pedsnn frames`: frames `{N}-{Y}.png` (or `{N}.png` unlabelled) written with a size check, and
`manifest.json` closing the folder with every file's size and checksum (so a damaged folder is
found on the next run). The folder itself is built under a temporary name by the caller
(`pedsnn.infra.atomic.atomic_path`) and renamed when complete."""

import hashlib
import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from ..errors import PedsnnError
from ..infra.atomic import write_bytes

MANIFEST = "manifest.json"  # the sequence manifest (the run folder's split_manifest.json is another file)

# SOURCE frames hold three values in runs: for cv2, no PNG filter and run-length deflate encode them
# in half the time of its default, and smaller (docs/benchmarks.md); encode_grey_png is faster still
SOURCE_PNG = (cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_chunk(tag, data):
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def encode_grey_png(image, level=1) -> bytes:
    """A 2-D uint8 image as an 8-bit greyscale PNG: rows unfiltered, deflated by ISA-L (python-isal)
    at `level`. A SOURCE frame encodes in a fifth of cv2.imencode's time at SOURCE_PNG, for a file
    about 1.7x as large (docs/benchmarks.md#measured-choices); any PNG reader decodes it."""
    from isal import isal_zlib

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 2 or 0 in image.shape:
        raise PedsnnError(f"encode_grey_png: expected a non-empty 2-D uint8 image, got {image.dtype} {image.shape}")
    h, w = image.shape
    rows = np.zeros((h, w + 1), np.uint8)  # each row: its filter type (0, none), then its pixels
    rows[:, 1:] = image
    header = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)  # 8-bit greyscale, deflate, no interlace
    return (PNG_SIGNATURE + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", isal_zlib.compress(rows, level))
            + _png_chunk(b"IEND", b""))


def frame_name(n, label=None):
    """'{N}-{Y}.png' with a label, '{N}.png' without."""
    return f"{n}.png" if label is None else f"{n}-{int(label)}.png"


def write_png(path, image, params=()):
    """Encode in memory and write with a size check: cv2.imwrite reports success on a full disk
    and leaves a 0-byte file."""
    ok, buf = cv2.imencode(".png", image, list(params))
    if not ok:
        raise PedsnnError(f"{path}: cannot encode the frame as PNG")
    write_bytes(path, buf.tobytes())


def write_frame(folder, n, image, label=None) -> str:
    """Write SOURCE frame `n` into `folder`; returns its file name."""
    name = frame_name(n, label)
    if np.ndim(image) == 2 and np.asarray(image).dtype == np.uint8:
        write_bytes(Path(folder) / name, encode_grey_png(image))
    else:
        write_png(Path(folder) / name, image, SOURCE_PNG)
    return name


def _sha256(path, block=1 << 20):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def file_digests(seq_dir) -> dict:
    """{relative path: {"size", "sha256"}} of every file of a sequence folder but the manifest."""
    seq_dir = Path(seq_dir)
    return {str(p.relative_to(seq_dir)): {"size": p.stat().st_size, "sha256": _sha256(p)}
            for p in sorted(seq_dir.rglob("*")) if p.is_file() and p.name != MANIFEST}


def write_manifest(folder, manifest: dict) -> dict:
    """Close the folder: `manifest` plus the files' digests, as manifest.json."""
    manifest["files"] = file_digests(folder)
    write_bytes(Path(folder) / MANIFEST, json.dumps(manifest, indent=2).encode())
    return manifest


def damaged_files(seq_dir, manifest) -> list:
    """Files of a finished sequence that are missing, or differ in size or checksum from the
    manifest's record ("name: why"); [] for a manifest from before checksums were recorded."""
    seq_dir, bad = Path(seq_dir), []
    for name, rec in (manifest.get("files") or {}).items():
        p = seq_dir / name
        if not p.is_file():
            bad.append(f"{name}: missing")
        elif p.stat().st_size != rec.get("size"):
            bad.append(f"{name}: {p.stat().st_size} bytes, {rec.get('size')} recorded")
        elif _sha256(p) != rec.get("sha256"):
            bad.append(f"{name}: checksum differs")
    return bad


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
