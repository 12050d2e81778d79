"""`pedsnn synth` on its tiny size: layout, labels, determinism, the domains' differences."""

import json
import re

import cv2
import numpy as np
import pytest

from pedsnn.cli import main as cli_main
from pedsnn.config import DOMAINS
from pedsnn.data import dvspedx
from pedsnn.events.io import read_h5
from pedsnn.events.render import is_empty_frame, to_source_frames
from pedsnn.synth import SIZES, convert_scene, domains, scene, synth

pytestmark = pytest.mark.slow  # one tiny synth (~5 s) shared by the module, one more for determinism

FRAME = re.compile(r"(\d+)-([01])\.png")
VOLATILE = ("created", "seconds", "frames_per_second")  # manifest fields that record the run, not the data


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "data"
    roots = synth(out, seed=0, size="tiny", workers=1)
    return out, roots


def _sequences(root):
    return sorted(p for p in root.iterdir() if p.is_dir())


def _meta(seq):
    return json.loads((seq / "scene.json").read_text())


def _frames(seq):
    """{N: label} from the DVS frame names."""
    out = {}
    for f in seq.iterdir():
        if f.suffix == ".png":
            m = FRAME.fullmatch(f.name)
            assert m, f"{f}: not a DVS-PedX frame name"
            out[int(m.group(1))] = int(m.group(2))
    return out


def test_writes_three_domain_roots_in_the_dvspedx_layout(tiny):
    out, roots = tiny
    assert set(roots) == set(DOMAINS) and all(roots[d] == out / d for d in DOMAINS)
    for d in DOMAINS:
        found = dvspedx.discover(roots[d], d)  # the project's own reader parses every folder
        assert len(found) == SIZES["tiny"]["n_seq"]
        for seq in _sequences(roots[d]):
            names = _frames(seq)
            assert max(names) >= 59  # sequences of at least 60 source frames
            assert (seq / "events.h5").is_file() and (seq / "manifest.json").is_file()
            rgb = sorted((seq / "rgb").iterdir())  # rendered frame N beside DVS frame N, 64x64
            assert [p.name for p in rgb] == sorted(p.name for p in seq.glob("*.png"))
            assert cv2.imread(str(rgb[0])).shape == (64, 64, 3)
            img = cv2.imread(str(next(seq.glob("*.png"))), cv2.IMREAD_UNCHANGED)
            assert img.shape == (128, 128) and set(np.unique(img)) <= {0, 127, 255}


def test_classes_are_balanced_and_labels_follow_the_crossing_motion(tiny):
    _, roots = tiny
    for d in DOMAINS:
        metas = [_meta(s) for s in _sequences(roots[d])]
        assert sum(m["crossing"] for m in metas) == len(metas) // 2
        for seq in _sequences(roots[d]):
            m, names = _meta(seq), _frames(seq)
            labels = np.array([int(c) for c in m["labels"]])
            assert all(labels[n] == y for n, y in names.items())  # file names carry the scene's labels
            if m["crossing"]:
                c = m["commit_frame"]
                assert labels[:c].sum() == 0 and labels[c:].all()  # 1 from the commitment frame on
            else:
                assert labels.sum() == 0


def test_same_seed_writes_identical_files_whatever_the_number_of_workers(tiny, tmp_path):
    out, _ = tiny
    assert cli_main(["synth", str(tmp_path / "again"), "--size", "tiny", "--seed", "0", "--workers", "2"]) == 0
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "again") for p in (tmp_path / "again").rglob("*") if p.is_file())
    for rel in files:
        a, b = out / rel, tmp_path / "again" / rel
        if rel.name == "manifest.json":
            ma, mb = json.loads(a.read_text()), json.loads(b.read_text())
            for k in VOLATILE:
                ma.pop(k, None), mb.pop(k, None)
            assert ma == mb, rel
        else:
            assert a.read_bytes() == b.read_bytes(), rel


def test_jaad_frames_are_the_non_empty_renderings_of_the_emulated_events(tiny):
    _, roots = tiny
    for d in DOMAINS:
        for seq in _sequences(roots[d]):
            man = json.loads((seq / "manifest.json").read_text())
            assert man["params"]["empty_filter"] is (d == "jaad")
            assert man["params"]["emulator"]["pos_thres"] == 0.15 and man["params"]["emulator"]["cutoff_hz"] == 15.0
            if d != "jaad":
                continue
            # the written frames are exactly the non-empty renderings of events.h5
            events, frame_idx = read_h5(seq / "events.h5", with_frame_idx=True)
            n = _meta(seq)["source_frames"]
            t = np.arange(n) / 30.0
            dvs = to_source_frames(events, t, 128, 128)
            kept = {i + 1 for i in range(n - 1) if not is_empty_frame(dvs[i])}
            assert set(_frames(seq)) == kept
            assert _meta(seq)["empty_removed"] == (n - 1) - len(kept)


def _still_scene():
    """A waiting pedestrian seen from a stopped car: a scene with empty event frames."""
    for i in range(100):
        sc = scene.sample_scene(np.random.default_rng(i), False, 60, 128, 128, ppm=12.0, stopped=True, shake=0.0)
        if sc.behaviour in ("wait", "stand") and not any(np.ptp(c.z) for c in sc.cars):
            return sc
    raise AssertionError("no still scene drawn")


def test_empty_frames_of_a_still_scene_are_removed_for_jaad_only(tmp_path):
    sc = _still_scene()
    jaad = convert_scene(sc, domains.sample_look(np.random.default_rng(0), "jaad"), tmp_path / "j", 1)
    carla = convert_scene(sc, domains.sample_look(np.random.default_rng(0), "carla_normal"), tmp_path / "c", 1)
    assert jaad["empty_removed"] > 0 and jaad["dvs_frames"] + jaad["empty_removed"] == sc.n_frames - 1
    assert carla["empty_removed"] == 0 and carla["dvs_frames"] == sc.n_frames - 1
    assert len(list((tmp_path / "j").glob("*.png"))) == jaad["dvs_frames"]


def test_adverse_domain_has_more_noise_and_weaker_pedestrian_signal(tiny):
    out, _ = tiny
    s = json.loads((out / "synth.json").read_text())["domains"]
    normal, adverse = s["carla_normal"], s["carla_adverse"]

    def snr(x):
        return x["pedestrian_event_density"] / x["background_event_density"]

    assert adverse["background_event_density"] > normal["background_event_density"]
    assert snr(adverse) < snr(normal)
    assert set(adverse["looks"]) <= set(domains.ADVERSE_KINDS) and len(adverse["looks"]) >= 2
