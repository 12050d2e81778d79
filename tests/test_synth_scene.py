"""The scene renderer: crossing is told by motion, not by where or how the pedestrian starts."""

import numpy as np
import pytest

from pedsnn.errors import PedsnnError
from pedsnn.synth import domains, make_sequence, scene, synth


def _scenes(n=40):
    # tiny textures (ppm) keep sampling fast; the motion and placement do not depend on them
    return [scene.sample_scene(np.random.default_rng(i), i % 2 == 0, 75, 64, 64, ppm=2.0) for i in range(n)]


def test_crossing_pedestrians_walk_off_the_kerb_and_others_stay_on_the_pavement():
    for sc in _scenes():
        x = sc.people[0].track[:, 0]
        if sc.crossing:
            assert x[: sc.commit].min() > scene.KERB_R  # on the pavement until committing
            assert x[-1] < scene.KERB_R - 0.3  # then out in the lane
            assert sc.labels[sc.commit] == 1 and sc.labels[: sc.commit].sum() == 0
        else:
            assert x.min() > scene.KERB_R and np.ptp(x) < 0.1 and sc.labels.sum() == 0


def test_first_frame_placement_does_not_give_the_class_away():
    first = {True: [], False: []}
    for sc in _scenes(160):
        X, Z, heading, speed, _ = sc.people[0].track[0]
        first[sc.crossing].append((X, Z, speed))
    a, b = np.array(first[True]), np.array(first[False])
    # as many walking and as many at the kerb in both classes
    assert abs((a[:, 2] > 0).mean() - (b[:, 2] > 0).mean()) < 0.15
    assert abs((a[:, 0] < scene.KERB_R + 0.55).mean() - (b[:, 0] < scene.KERB_R + 0.55).mean()) < 0.15
    # same ranges of distance from the kerb, depth and speed in both classes
    for k in range(3):
        lo, hi = max(a[:, k].min(), b[:, k].min()), min(a[:, k].max(), b[:, k].max())
        assert hi > lo
    for k in range(2):  # distance from the kerb, depth
        assert abs(np.median(a[:, k]) - np.median(b[:, k])) < 0.25 * np.ptp(np.r_[a[:, k], b[:, k]])


def test_frames_are_deterministic_and_the_figure_moves():
    sc = scene.sample_scene(np.random.default_rng(3), True, 30, 96, 96, ppm=8.0)
    sc2 = scene.sample_scene(np.random.default_rng(3), True, 30, 96, 96, ppm=8.0)
    look = domains.sample_look(np.random.default_rng(0), "jaad")
    f0 = scene.render_frame(sc, 20, look)
    assert f0.shape == (96, 96, 3) and f0.dtype == np.uint8
    assert np.array_equal(f0, scene.render_frame(sc2, 20, domains.sample_look(np.random.default_rng(0), "jaad")))
    u0 = scene.person_box(sc, 0)
    u1 = scene.person_box(sc, 29)
    assert u0 != u1


def test_adverse_looks_darken_fog_or_add_streaks():
    sc = scene.sample_scene(np.random.default_rng(5), False, 10, 96, 96, ppm=8.0)
    clear = scene.render_frame(sc, 5).astype(float)
    for kind in domains.ADVERSE_KINDS:
        look = domains.sample_look(np.random.default_rng(1), "carla_adverse", kind)
        img = scene.render_frame(sc, 5, look).astype(float)
        assert img.std() < clear.std()  # all of them lower the contrast
        if "night" in kind:
            assert img.mean() < 0.7 * clear.mean()


def test_another_seed_draws_other_scenes():
    a, _, _ = make_sequence(0, "carla_normal", 0, (60, 64))
    b, _, _ = make_sequence(1, "carla_normal", 0, (60, 64))
    assert not np.array_equal(a.people[0].track, b.people[0].track)


def test_bad_size_and_output_path_are_user_errors(tmp_path):
    with pytest.raises(PedsnnError, match="unknown size"):
        synth(tmp_path / "x", size="huge")
    with pytest.raises(PedsnnError, match="seed"):
        synth(tmp_path / "x", seed=-1, size="tiny")
    (tmp_path / "file").write_text("")
    with pytest.raises(PedsnnError, match="not a folder"):
        synth(tmp_path / "file", size="tiny")
