"""Frame sources: real video and GIF, frame folders, and every bad input with a clear error."""

import re

import cv2
import numpy as np
import pytest
from helpers import SHARED, need

from pedsnn.errors import PedsnnError
from pedsnn.events.sources import (
    FolderSource,
    VideoSource,
    list_frame_files,
    open_source,
)

VTEST = SHARED / "video" / "vtest.avi"
GIF = SHARED / "jaad_gifs" / "crossing_truth_vid_231.gif"


def write_frames(folder, n=6, size=(40, 30), start=0):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(start, start + n):
        img = np.full((size[1], size[0], 3), 20 * i % 256, np.uint8)
        cv2.imwrite(str(folder / f"{i}.png"), img)
    return folder


def mjpg_video(path, n=20, corrupt=None):
    """A tiny MJPG AVI; `corrupt=k` overwrites part of frame k's JPEG data (FFmpeg then refuses it)."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(n):
        f = np.full((48, 64, 3), 40 + 5 * i, np.uint8)
        f[10:20, 2 * i : 2 * i + 10] = 255
        w.write(f)
    w.release()
    if corrupt is not None:
        data = bytearray(path.read_bytes())
        starts = [m.start() for m in re.finditer(b"\xff\xd8\xff", bytes(data))]  # one JPEG per frame
        assert len(starts) == n
        data[starts[corrupt] + 200 : starts[corrupt] + 260] = b"\xff" * 60
        path.write_bytes(bytes(data))
    return path


def test_real_video_is_probed_and_read_in_order():
    src = open_source(need(VTEST), max_frames=12)
    assert isinstance(src, VideoSource)
    assert (src.width, src.height, src.fps, src.n_frames, src.n_expected) == (768, 576, 10.0, 795, 12)
    frames = list(src)
    assert [i for i, _ in frames] == list(range(12))
    assert all(f.shape == (576, 768, 3) and f.dtype == np.uint8 for _, f in frames)


def test_gif_reads_with_opencv_headless():
    src = open_source(need(GIF))
    assert (src.width, src.height, src.n_frames) == (208, 128, 32)
    frames = list(src)
    assert len(frames) == 32 and src.skipped == [] and src.n_read == 32
    assert not np.array_equal(frames[0][1], frames[-1][1])  # real, moving content


def test_fps_override_and_bad_fps(tmp_path):
    video = mjpg_video(tmp_path / "v.avi", n=4)
    assert open_source(video, fps=25).fps == 25.0
    for fps in (0, -5, float("nan")):
        with pytest.raises(PedsnnError, match="fps must be positive"):
            open_source(video, fps=fps)
        with pytest.raises(PedsnnError, match="fps must be positive"):
            FolderSource(write_frames(tmp_path / "f"), fps)


def test_missing_and_unreadable_video_name_the_file(tmp_path):
    with pytest.raises(PedsnnError, match=r"nothere.mp4: no such video"):
        open_source(tmp_path / "nothere.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 50)
    with pytest.raises(PedsnnError, match=r"junk.mp4: cannot read this video"):
        open_source(junk)
    empty = tmp_path / "empty.avi"
    empty.write_bytes(b"")
    with pytest.raises(PedsnnError, match=r"empty.avi: cannot read"):
        open_source(empty)


def test_corrupt_frame_in_the_middle_of_a_video_stops_or_is_skipped(tmp_path):
    good = [f for _, f in open_source(mjpg_video(tmp_path / "good.avi"))]
    bad = mjpg_video(tmp_path / "bad.avi", corrupt=10)
    with pytest.raises(PedsnnError, match=r"bad.avi: frame 10 of 20 cannot be decoded.*--on-corrupt skip"):
        list(open_source(bad))
    src = open_source(bad, on_corrupt="skip")
    frames = dict(src)
    assert sorted(frames) == [i for i in range(20) if i != 10] and src.skipped == [10]
    assert np.array_equal(frames[11], good[11])  # indices stay aligned after the gap


def test_truncated_video_is_reported(tmp_path):
    video = mjpg_video(tmp_path / "v.avi")
    data = video.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) * 2 // 3])  # the header still declares 20 frames
    with pytest.raises(PedsnnError, match=r"cut.avi: frame \d+ of 20 cannot be decoded"):
        list(open_source(cut))


def test_frame_folder_is_read_in_numeric_order(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in (0, 1, 2, 9, 10, 11):
        cv2.imwrite(str(folder / f"frame_{i}.png"), np.full((8, 8, 3), i, np.uint8))
    (folder / "notes.txt").write_text("ignored")
    (folder / "sub").mkdir()
    assert [p.name for p in list_frame_files(folder)][2:4] == ["frame_2.png", "frame_9.png"]
    src = open_source(folder, fps=10)
    assert isinstance(src, FolderSource) and src.n_frames == 6
    assert [int(f[0, 0, 0]) for _, f in src] == [0, 1, 2, 9, 10, 11]


def test_frame_folder_needs_fps_and_frames(tmp_path):
    with pytest.raises(PedsnnError, match="pass --fps"):
        open_source(write_frames(tmp_path / "f"))
    with pytest.raises(PedsnnError, match="needs at least 2 frame images"):
        open_source(write_frames(tmp_path / "one", n=1), fps=10)
    with pytest.raises(PedsnnError, match="frame folder not found"):
        FolderSource(tmp_path / "none", 10)


def test_corrupt_frame_in_a_folder_names_it_stop_or_skip(tmp_path):
    folder = write_frames(tmp_path / "f", n=6)
    (folder / "3.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(PedsnnError, match=r"3.png: frame 3 cannot be read"):
        list(open_source(folder, fps=10))
    src = open_source(folder, fps=10, on_corrupt="skip")
    assert [i for i, _ in src] == [0, 1, 2, 4, 5] and src.skipped == [3]


def test_truncated_jpeg_in_a_folder_is_corrupt_not_half_grey(tmp_path):
    folder = tmp_path / "f"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        cv2.imwrite(str(folder / f"{i:05d}.jpg"), rng.integers(0, 255, (30, 40, 3), dtype=np.uint8))
    data = (folder / "00002.jpg").read_bytes()
    (folder / "00002.jpg").write_bytes(data[: len(data) // 2])  # OpenCV alone would decode this
    with pytest.raises(PedsnnError, match=r"00002.jpg: frame 2 cannot be read"):
        list(open_source(folder, fps=10))


def test_frames_of_changing_size_name_the_file(tmp_path):
    folder = write_frames(tmp_path / "f", n=5)
    cv2.imwrite(str(folder / "2.png"), np.zeros((31, 40, 3), np.uint8))
    with pytest.raises(PedsnnError, match=r"2.png: frame is 40x31, earlier frames are 40x30"):
        list(open_source(folder, fps=10))


def test_grey_and_16_bit_frames_arrive_as_8_bit_bgr(tmp_path):
    folder = tmp_path / "f"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), np.full((6, 8), 100, np.uint8))
    cv2.imwrite(str(folder / "1.png"), np.full((6, 8), 100 * 257, np.uint16))
    frames = [f for _, f in open_source(folder, fps=5)]
    assert all(f.shape == (6, 8, 3) and f.dtype == np.uint8 for f in frames)
    assert int(frames[1][0, 0, 0]) == 100


def test_bad_options(tmp_path):
    video = mjpg_video(tmp_path / "v.avi", n=4)
    with pytest.raises(PedsnnError, match="on_corrupt must be one of stop, skip"):
        open_source(video, on_corrupt="ignore")
    with pytest.raises(PedsnnError, match="max_frames must be at least 2"):
        open_source(video, max_frames=1)
