"""The JAAD reader on the real JAAD 2.0 annotations (all 346 videos) and on broken copies of them."""

import shutil
import tarfile

import numpy as np
import pytest
from helpers import SHARED, need

from pedsnn.data import jaad
from pedsnn.errors import PedsnnError

TARBALL = SHARED / "jaad" / "JAAD_annotations_core_7712f55.tar.xz"


@pytest.fixture(scope="session")
def jaad_root(tmp_path_factory):
    need(TARBALL, "real JAAD annotations")
    root = tmp_path_factory.mktemp("jaad")
    with tarfile.open(TARBALL) as tar:
        tar.extractall(root, filter="data")
    return root


@pytest.fixture(scope="session")
def videos(jaad_root):
    return jaad.read_annotations(jaad_root)


@pytest.mark.slow  # ~3.5 s idle (2 s of it parsing 133 MB of XML), more on a loaded machine
def test_all_346_videos_269_with_a_crossing_frame_and_77_without(videos):
    assert len(videos) == 346
    with_crossing = [v for v in videos.values() if v.has_crossing]
    assert len(with_crossing) == 269
    assert len(videos) - len(with_crossing) == 77
    assert sum(v.n_frames for v in videos.values()) == 82032
    assert sum(int(v.labels.sum()) for v in videos.values()) == 44682  # crossing frames
    sizes = {(v.width, v.height) for v in videos.values()}
    assert sizes == {(1920, 1080), (1280, 720)}
    assert sum((v.width, v.height) == (1280, 720) for v in videos.values()) == 10
    assert {"clear", "cloudy", "rain", "snow"} <= {v.weather for v in videos.values()}
    assert all(v.labels.dtype == np.uint8 and v.labels.shape == (v.n_frames,) for v in videos.values())


@pytest.mark.slow  # parses the 133 MB of XML a second time
def test_golden_counts_recounted_from_the_xml_directly(jaad_root, videos):
    """The numbers above from xml.etree alone: videos = annotation files, frames = <meta><task><size>,
    crossing frames = frames with a behavioural pedestrian (id ending in b) at cross=crossing, and the
    19,894 clips = sum over videos of floor((F - 9) / 4) + 1 (T = 9, stride 4)."""
    import xml.etree.ElementTree as ET

    n_videos = n_frames = n_crossing_frames = n_crossing_videos = n_clips = 0
    for xml in sorted((jaad_root / "annotations").glob("video_*.xml")):
        root = ET.parse(xml).getroot()
        size = int(root.find("meta/task/size").text)
        crossing = set()
        for track in root.iter("track"):
            if track.get("label") != "pedestrian":
                continue
            for box in track.iter("box"):
                a = {x.get("name"): x.text for x in box.iter("attribute")}
                if a.get("id", "").endswith("b") and a.get("cross") == "crossing":
                    crossing.add(int(box.get("frame")))
        n_videos += 1
        n_frames += size
        n_crossing_frames += len(crossing)
        n_crossing_videos += bool(crossing)
        n_clips += (size - 9) // 4 + 1 if size >= 9 else 0
    assert (n_videos, n_crossing_videos, n_frames, n_crossing_frames) == (346, 269, 82032, 44682)
    assert n_clips == 19894 == sum((v.n_frames - 9) // 4 + 1 for v in videos.values())


def test_video_metadata_comes_from_the_annotation_meta(jaad_root):
    v = jaad.read_video_annotation(jaad_root / "annotations" / "video_0001.xml")
    assert (v.vid, v.n_frames, v.width, v.height, v.weather, v.time_of_day) == (
        "video_0001", 600, 1920, 1080, "cloudy", "daytime")
    assert not v.has_crossing
    assert jaad.read_annotations(jaad_root, vids=["video_0002"])["video_0002"].n_frames == 210


def test_label_is_one_exactly_where_a_behavioural_pedestrian_crosses(jaad_root):
    # an independent count straight from the XML, for a video that is partly crossing
    import xml.etree.ElementTree as ET

    vid = "video_0002"
    labels = jaad.read_video_annotation(jaad_root / "annotations" / f"{vid}.xml").labels
    assert 0 < labels.mean() < 1
    frames = set()
    for track in ET.parse(jaad_root / "annotations" / f"{vid}.xml").getroot().iter("track"):
        for box in track.iter("box"):
            a = {x.get("name"): x.text for x in box.iter("attribute")}
            if track.get("label") == "pedestrian" and a["id"].endswith("b") and a["cross"] == "crossing":
                frames.add(int(box.get("frame")))
    assert set(np.flatnonzero(labels).tolist()) == frames


def test_official_split_lists(jaad_root):
    sizes = {name: {k: len(v) for k, v in jaad.read_split_ids(jaad_root, name).items()} for name in jaad.SPLIT_NAMES}
    assert sizes == {
        "default": {"train": 177, "val": 29, "test": 117},
        "high_visibility": {"train": 182, "val": 30, "test": 121},
        "all_videos": {"train": 188, "val": 32, "test": 126},
    }
    split = jaad.read_split_ids(jaad_root / "split_ids" / "default")  # the folder itself works too
    assert split["train"][0] == "video_0001" and not set(split["train"]) & set(split["test"])


def test_missing_split_list_is_a_clear_error(jaad_root, tmp_path):
    with pytest.raises(PedsnnError, match="no JAAD split lists 'nonexistent'"):
        jaad.read_split_ids(jaad_root, "nonexistent")


def test_video_in_two_splits_is_refused(jaad_root, tmp_path):
    d = tmp_path / "split"
    shutil.copytree(jaad_root / "split_ids" / "default", d)
    (d / "test.txt").write_text((d / "test.txt").read_text() + "video_0001\n")
    with pytest.raises(PedsnnError, match=r"test.txt: video_0001 is also in train.txt"):
        jaad.read_split_ids(d)


def test_broken_annotation_xml_names_the_file(jaad_root, tmp_path):
    bad = tmp_path / "video_0001.xml"
    bad.write_text((jaad_root / "annotations" / "video_0001.xml").read_text()[:5000])
    with pytest.raises(PedsnnError, match=r"video_0001.xml: not valid XML"):
        jaad.read_video_annotation(bad)
    with pytest.raises(PedsnnError, match="annotation file not found"):
        jaad.read_video_annotation(tmp_path / "video_9999.xml")
    with pytest.raises(PedsnnError, match="no JAAD annotations"):
        jaad.read_annotations(tmp_path / "nowhere")


def test_unknown_cross_value_is_refused(jaad_root, tmp_path):
    text = (jaad_root / "annotations" / "video_0002.xml").read_text()
    bad = tmp_path / "video_0002.xml"
    bad.write_text(text.replace('<attribute name="cross">crossing<', '<attribute name="cross">maybe<', 1))
    with pytest.raises(PedsnnError, match=r"video_0002.xml: pedestrian .* cross='maybe'"):
        jaad.read_video_annotation(bad)


@pytest.mark.slow
def test_paper_protocol_leaks_for_nearly_all_test_clips_on_the_real_jaad_video_structure(videos):
    """docs/data.md#why-clip-splits-leak: neighbouring clips share 5 of 9 frames, so a clip-level split of the real JAAD
    videos puts a near-duplicate of ~99 % of test clips in training; sequence-grouped splits none."""
    from types import SimpleNamespace

    from pedsnn.config import Config
    from pedsnn.data.clips import make_clips
    from pedsnn.data.splits import leakage_audit, make_splits

    seqs = [SimpleNamespace(id=v.vid, domain="jaad", n_frames=v.n_frames, labels=v.labels) for v in videos.values()]
    table = make_clips(seqs)
    audits = {}
    for protocol in ("paper", "grouped"):
        splits, _ = make_splits(table, seqs, Config(protocol=protocol))
        audits[protocol] = leakage_audit(table, splits)[0]
    assert audits["paper"]["test_clips_sharing_frames_with_train"] >= 0.97
    assert audits["grouped"] == {k: 0.0 for k in audits["grouped"]}
