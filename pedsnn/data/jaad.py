"""JAAD 2.0 annotations: per-frame crossing labels, video metadata and the official splits (docs/data.md#jaad).

The layout is that of the public JAAD repository (github.com/ykotseruba/JAAD):
`annotations/video_XXXX.xml` (CVAT "interpolation" dumps, one per video), beside it
`annotations_attributes/video_XXXX_attributes.xml` (one record per behavioural pedestrian: age,
crossing point, ...; nothing per video or per frame, so this reader does not need it) and
`split_ids/{default,high_visibility,all_videos}/{train,val,test}.txt`.

Everything per video lives in the annotation XML's `<meta><task>`: `<size>` (the frame count),
`<original_size><width|height>` and `<video_attributes><time_of_day|weather|location>`. Per frame,
a `<track label="pedestrian">` (behavioural pedestrians: ids end in `b`) has one `<box frame=...>`
per frame it is visible in, with an `<attribute name="cross">` of `crossing` / `not-crossing`.
"""

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PedsnnError

SPLITS = ("train", "val", "test")
SPLIT_NAMES = ("default", "high_visibility", "all_videos")
CROSS_VALUES = {"not-crossing": 0, "crossing": 1}
MAX_META = 10**7  # frames or pixels: anything larger is a damaged file, not a video
VIDEO_ID = re.compile(r"video_\d{4}$")


@dataclass
class JaadVideo:
    vid: str  # "video_0001"
    n_frames: int
    width: int
    height: int
    weather: str  # clear | cloudy | rain | snow | ... as annotated ("n/a" exists)
    time_of_day: str  # daytime | nighttime | afternoon | evening | ... as annotated
    labels: np.ndarray  # uint8 [n_frames]: 1 where a behavioural pedestrian has cross=crossing

    @property
    def has_crossing(self) -> bool:
        return bool(self.labels.any())


def _meta_int(task, path, xml_path):
    text = task.findtext(path)
    try:
        return int(text)
    except (TypeError, ValueError):
        raise PedsnnError(f"{xml_path}: <meta><task><{path}> missing or not an integer ({text!r})") from None


def _box_frame(box, attrs, xml_path):
    """The box's frame number; a box without one, or with a negative size, is a damaged file."""
    where = f"{xml_path}: pedestrian {attrs.get('id')} box"
    text = box.get("frame")
    try:
        frame = int(text)
    except (TypeError, ValueError):
        raise PedsnnError(f"{where}: frame={text!r} is missing or not an integer; the annotation file is damaged") from None
    coords = {k: box.get(k) for k in ("xtl", "ytl", "xbr", "ybr") if box.get(k) is not None}
    try:
        xtl, ytl, xbr, ybr = (float(coords.get(k, 0)) for k in ("xtl", "ytl", "xbr", "ybr"))
    except ValueError:
        raise PedsnnError(f"{where} at frame {frame}: corners {coords} are not numbers") from None
    if len(coords) == 4 and not (xbr >= xtl and ybr >= ytl):
        raise PedsnnError(f"{where} at frame {frame}: negative size (xtl={xtl:g}, ytl={ytl:g}, xbr={xbr:g}, ybr={ybr:g})")
    return frame


def read_video_annotation(xml_path) -> JaadVideo:
    """Parse one `annotations/video_XXXX.xml` into metadata and per-frame crossing labels."""
    xml_path = Path(xml_path)
    try:
        root = ET.parse(xml_path).getroot()
    except FileNotFoundError:
        raise PedsnnError(f"{xml_path}: annotation file not found") from None
    except OSError as e:
        raise PedsnnError(f"{xml_path}: cannot read annotation file ({e.strerror or e})") from None
    except ET.ParseError as e:
        raise PedsnnError(f"{xml_path}: not valid XML ({e})") from None
    task = root.find("meta/task")
    if root.tag != "annotations" or task is None:
        raise PedsnnError(f"{xml_path}: not a JAAD annotation file (no <annotations><meta><task>)")
    n_frames = _meta_int(task, "size", xml_path)
    width = _meta_int(task, "original_size/width", xml_path)
    height = _meta_int(task, "original_size/height", xml_path)
    for name, value, low in (("size", n_frames, 0), ("original_size/width", width, 1), ("original_size/height", height, 1)):
        if not low <= value <= MAX_META:
            raise PedsnnError(f"{xml_path}: <meta><task><{name}> is {value}, expected {low}..{MAX_META}")
    vid = task.findtext("name") or xml_path.stem

    labels = np.zeros(n_frames, np.uint8)
    for track in root.iterfind("track[@label='pedestrian']"):
        for box in track.iterfind("box"):
            attrs = {a.get("name"): a.text for a in box.iterfind("attribute")}
            if not (attrs.get("id") or "").endswith("b"):
                continue  # only behavioural pedestrians carry a meaningful `cross`
            cross = attrs.get("cross")
            if cross not in CROSS_VALUES:
                raise PedsnnError(
                    f"{xml_path}: pedestrian {attrs.get('id')} frame {box.get('frame')}: "
                    f"cross={cross!r}, expected one of {', '.join(CROSS_VALUES)}"
                )
            frame = _box_frame(box, attrs, xml_path)
            if not 0 <= frame < n_frames:
                raise PedsnnError(f"{xml_path}: box at frame {frame} outside the video's {n_frames} frames")
            if CROSS_VALUES[cross]:
                labels[frame] = 1
    return JaadVideo(
        vid=vid,
        n_frames=n_frames,
        width=width,
        height=height,
        weather=task.findtext("video_attributes/weather") or "n/a",
        time_of_day=task.findtext("video_attributes/time_of_day") or "n/a",
        labels=labels,
    )


def annotations_dir(root) -> Path:
    """`root/annotations` for a JAAD root, or `root` itself when it is the annotations folder."""
    root = Path(root)
    for d in (root / "annotations", root):
        if d.is_dir() and any(d.glob("video_*.xml")):
            return d
    raise PedsnnError(f"{root}: no JAAD annotations (expected {root / 'annotations'}/video_XXXX.xml)")


def read_annotations(root, vids=None) -> dict[str, JaadVideo]:
    """All videos of a JAAD root (or only `vids`), keyed by video id, in id order."""
    d = annotations_dir(root)
    if vids is None:
        paths = sorted(p for p in d.glob("video_*.xml") if VIDEO_ID.match(p.stem))
    else:
        paths = [d / f"{v}.xml" for v in sorted(vids)]
    return {p.stem: read_video_annotation(p) for p in paths}


def _split_dir(root, name):
    root = Path(root)
    # A JAAD root, its split_ids folder, or one split folder itself (config key `jaad_split_ids`).
    for d in (root / "split_ids" / name, root / name, root):
        if all((d / f"{s}.txt").is_file() for s in SPLITS):
            return d
    raise PedsnnError(f"{root}: no JAAD split lists '{name}' (expected split_ids/{name}/{{train,val,test}}.txt)")


def split_dir(root, name="default") -> Path:
    """The folder holding the official split `name`'s train/val/test.txt under a JAAD root."""
    return _split_dir(root, name)


def read_split_ids(root, name="default") -> dict[str, list[str]]:
    """The official split `name` (default | high_visibility | all_videos) as {train, val, test} -> video ids."""
    d = _split_dir(root, name)
    out, seen = {}, {}
    for s in SPLITS:
        path = d / f"{s}.txt"
        ids = [line.strip() for line in path.read_text().splitlines() if line.strip()]
        for v in ids:
            if not VIDEO_ID.match(v):
                raise PedsnnError(f"{path}: {v!r} is not a JAAD video id (video_XXXX)")
            if v in seen:
                raise PedsnnError(f"{path}: {v} is also in {seen[v]}.txt")
            seen[v] = s
        out[s] = ids
    return out
