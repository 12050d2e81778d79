"""Clips (docs/data.md#clips): windows of T consecutive frames, stride `stride`, inside one sequence.

A clip's label is the max of its frame labels (crossing if any frame is crossing). Sequences
shorter than T give no clip; they are skipped and counted so the manifest can report them.
"""

from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


@dataclass
class ClipTable:
    """One row per clip; `seq` indexes the sequence list the table was built from."""

    domain: np.ndarray  # str
    seq: np.ndarray  # int64
    start: np.ndarray  # int64, frame index (position in the sequence, not the file's N)
    label: np.ndarray  # int64, 0/1 (-1 for unlabelled sequences)
    skipped: dict = field(default_factory=dict)  # {domain: [ids of sequences shorter than T]}

    def __len__(self):
        return len(self.seq)


def clip_starts(n_frames: int, T: int = 9, stride: int = 4) -> np.ndarray:
    return np.arange(0, max(n_frames - T + 1, 0), stride, dtype=np.int64)


def clip_labels(frame_labels: np.ndarray, starts: np.ndarray, T: int = 9) -> np.ndarray:
    if len(starts) == 0:
        return np.zeros(0, np.int64)
    return sliding_window_view(np.asarray(frame_labels), T).max(axis=1)[starts].astype(np.int64)


def make_clips(sequences, T: int = 9, stride: int = 4) -> ClipTable:
    """Cut every sequence (anything with `.domain`, `.id`, `.n_frames`, `.labels`) into clips."""
    cols = {"domain": [], "seq": [], "start": [], "label": []}
    skipped = {}
    for i, s in enumerate(sequences):
        starts = clip_starts(s.n_frames, T, stride)
        if len(starts) == 0:
            skipped.setdefault(s.domain, []).append(s.id)
            continue
        labels = clip_labels(s.labels, starts, T) if s.labels is not None else np.full(len(starts), -1)
        cols["domain"].append(np.full(len(starts), s.domain))
        cols["seq"].append(np.full(len(starts), i, dtype=np.int64))
        cols["start"].append(starts)
        cols["label"].append(labels)
    if not cols["seq"]:
        return ClipTable(np.zeros(0, "<U16"), *(np.zeros(0, np.int64) for _ in range(3)), skipped=skipped)
    return ClipTable(
        domain=np.concatenate(cols["domain"]).astype("<U16"),
        seq=np.concatenate(cols["seq"]),
        start=np.concatenate(cols["start"]),
        label=np.concatenate(cols["label"]).astype(np.int64),
        skipped=skipped,
    )
