"""A tiny DVS-PedX-layout dataset written in milliseconds, shared by the training, evaluation and
report tests (imported as `from test_train_fixtures import ...`), and a check of it.

Each sequence shows a bright square's event outline; crossing sequences move it sideways (label 1
from frame `commit` on), non-crossing ones keep it in place.
"""

import cv2
import numpy as np

from pedsnn import config
from pedsnn.config import DOMAINS


def write_sequence(folder, n_frames, crossing, rng, rgb=False):
    folder.mkdir(parents=True)
    commit = n_frames // 3 if crossing else n_frames
    x, y = int(rng.integers(8, 20)), int(rng.integers(16, 40))
    for i in range(n_frames):
        img = np.full((64, 64), 127, np.uint8)
        if crossing and i >= commit:
            x = min(x + 2, 50)
        cv2.rectangle(img, (x, y), (x + 10, y + 18), 255, 1)
        cv2.rectangle(img, (x + 1, y + 1), (x + 9, y + 17), 0, 1)
        label = int(crossing and i >= commit)
        cv2.imwrite(str(folder / f"{i}-{label}.png"), img)
        if rgb:
            (folder / "rgb").mkdir(exist_ok=True)
            col = np.full((64, 64, 3), 90, np.uint8)  # as `convert --keep-rgb` writes them
            cv2.rectangle(col, (x, y), (x + 10, y + 18), (40, 40, 220), -1)
            cv2.imwrite(str(folder / "rgb" / f"{i}-{label}.png"), col)


def write_dataset(root, n_seq=6, n_frames=21, seed=0, rgb=False, domains=DOMAINS):
    """root/<domain>/seq_NNN/{N}-{Y}.png for every domain; half the sequences cross."""
    rng = np.random.default_rng(seed)
    for d in domains:
        for i in range(n_seq):
            write_sequence(root / d / f"seq_{i:03d}", n_frames, crossing=i % 2 == 0, rng=rng, rgb=rgb)
    return {d: str(root / d) for d in domains}


def tiny_config(root, **kw):
    """A config that trains in about a second per epoch on `write_dataset(root)`."""
    base = dict(**{d: str(root / d) for d in DOMAINS}, cache_dir=str(root / ".cache"), epochs=3, batch_size=8,
                workers=0, threads=1, bootstrap=50, max_train_clips=24)
    base.update(kw)
    return config.from_dict(base)


def test_tiny_dataset_has_both_classes_in_every_domain(tmp_path):
    from pedsnn.data.datasets import plan

    write_dataset(tmp_path, n_seq=4)
    _, table, _, _ = plan(tiny_config(tmp_path))
    for d in DOMAINS:
        assert set(table.label[table.domain == d].tolist()) == {0, 1}
