"""The commands of docs/real-data.md, each run on a stand-in JAAD root: the real annotations of two
videos, with short synthetic clips whose frame counts match the annotations' frame counts."""

import json
import shutil

import cv2
import numpy as np
import pytest

from pedsnn.cli import main as cli

VIDEOS = ("video_0002", "video_0003", "video_0008", "video_0009")


@pytest.fixture(scope="module")
def jaad_root(tmp_path_factory, jaad_annotations):
    full = jaad_annotations
    from pedsnn.data.jaad import read_annotations

    root = tmp_path_factory.mktemp("JAAD")
    (root / "annotations").mkdir()
    (root / "JAAD_clips").mkdir()
    shutil.copytree(full / "split_ids", root / "split_ids")
    for vid, v in read_annotations(full, vids=VIDEOS).items():
        shutil.copy(full / "annotations" / f"{vid}.xml", root / "annotations")
        w = cv2.VideoWriter(str(root / "JAAD_clips" / f"{vid}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 29.97, (96, 64))
        for i in range(v.n_frames):  # a bright bar sweeping over a textured background: events every frame
            img = np.full((64, 96, 3), 60, np.uint8)
            img[:, (i * 3) % 96:(i * 3) % 96 + 8] = 220
            w.write(img)
        w.release()
    return root


@pytest.mark.slow  # convert 4 short videos, three 1-epoch runs (~1 min on 2 shared cores)
def test_real_data_guide_commands(jaad_root, tmp_path, capsys, one_thread):
    out = tmp_path / "dvs" / "jaad"
    assert cli(["audit", "--jaad-annotations", str(jaad_root)]) == 0
    assert cli(["convert", str(jaad_root), str(out), "--workers", "2", "--no-progress"]) == 0
    assert len([d for d in out.iterdir() if d.is_dir()]) == len(VIDEOS)
    # the guide gives no --empty-filter: a JAAD root gets the filter by default
    assert all(json.loads(m.read_text())["params"]["empty_filter"] is True for m in out.glob("*/manifest.json"))
    tiny = ["--epochs", "1", "--max-train-clips", "32", "--bootstrap", "20", "--workers", "0", "--threads", "1"]
    runs = tmp_path / "runs"
    assert cli(["train", "--out", str(runs / "paper"), "--protocol", "paper", "--jaad", str(out), *tiny]) == 0
    assert cli(["train", "--out", str(runs / "grouped"), "--jaad", str(out), *tiny]) == 0
    assert cli(["evaluate", str(runs / "grouped" / "best.pt")]) == 0
    assert cli(["audit", str(runs / "paper" / "split_manifest.json")]) == 0
    assert json.loads((runs / "paper" / "split_manifest.json").read_text())["leaky"] is True
    assert cli(["train", "--out", str(runs / "grouped"), "--resume"]) == 0
    png = tmp_path / "p.png"
    assert cli(["predict", str(runs / "grouped" / "best.pt"), str(out / "video_0002"), "--plot", str(png)]) == 0
    assert png.is_file()
