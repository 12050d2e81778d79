"""Helpers for the data-layer tests: tiny DVS-PedX-layout datasets written with cv2.imwrite."""

from pathlib import Path

import cv2
import numpy as np

from pedsnn.config import Config


def frame_image(n, size=64, value=None, colour=False):
    """A small DVS-like frame (0/127/255 pattern); `value` fills it with one grey level instead."""
    if value is not None:
        img = np.full((size, size), value, np.uint8)
    else:
        rng = np.random.default_rng(n)
        img = rng.choice(np.array([0, 127, 255], np.uint8), size=(size, size), p=[0.1, 0.8, 0.1])
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if colour else img


def write_sequence(folder, labels, size=64, ext="png", start=0, value_of=None, colour=False):
    """Frames `{N}-{Y}.ext` (or `{N}.ext` when labels is an int count) in `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    unlabelled = isinstance(labels, int)
    n_frames = labels if unlabelled else len(labels)
    for i in range(n_frames):
        n = start + i
        name = f"{n}.{ext}" if unlabelled else f"{n}-{int(labels[i])}.{ext}"
        value = value_of(i) if value_of else None
        cv2.imwrite(str(folder / name), frame_image(n, size, value, colour))
    return folder


def onset_labels(n_frames, onset):
    """0 before `onset`, 1 from it on (onset None: never crossing)."""
    y = np.zeros(n_frames, np.uint8)
    if onset is not None:
        y[onset:] = 1
    return y


def write_domain(root, n_seq=6, n_frames=40, size=64, prefix="seq"):
    """`n_seq` sequences; every other one crosses from its middle on, the rest never cross."""
    root = Path(root)
    for i in range(n_seq):
        onset = n_frames // 2 if i % 2 == 0 else None
        write_sequence(root / f"{prefix}_{i:03d}", onset_labels(n_frames, onset), size=size)
    return root


def write_dataset(base, domains=("jaad", "carla_normal", "carla_adverse"), n_seq=6, n_frames=40, size=64):
    base = Path(base)
    return {d: str(write_domain(base / d, n_seq, n_frames, size, prefix="video" if d == "jaad" else "seq"))
            for d in domains}


def make_cfg(tmp_path, roots, **kw):
    kw.setdefault("cache_dir", str(Path(tmp_path) / "cache"))
    kw.setdefault("workers", 0)
    return Config(**roots, **kw)
