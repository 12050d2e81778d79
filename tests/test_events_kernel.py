"""The emulator's C kernel (pedsnn/events/csrc/emulate.c) gives the NumPy path's events bit for bit."""

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
from helpers import SHARED, make_emulator, need, need_emulator_kernel

from pedsnn.errors import PedsnnError
from pedsnn.events import emulate, preprocess
from pedsnn.events.emulate import draw_normal_f32

CONFIGS = [{}, {"shot_noise_rate_hz": 5.0}, {"refractory_period_s": 0.01},
           {"refractory_period_s": 0.01, "shot_noise_rate_hz": 2.0}, {"leak_rate_hz": 0.0},
           {"model": "paper"}, {"model": "paper", "cutoff_hz": 0.0}, {"timestamps": "float64"},
           {"sigma_thres": 0.0, "pos_thres": 0.2, "neg_thres": 0.1}]


@pytest.fixture(autouse=True)
def kernel():
    return need_emulator_kernel()


def assert_same_runs(frames, times, width, height, **kw):
    c = make_emulator(width, height, seed=3, kernel="c", **kw)
    n = make_emulator(width, height, seed=3, kernel="numpy", **kw)
    assert (c.kernel, n.kernel) == ("c", "numpy")
    total = 0
    for i, (f, t) in enumerate(zip(frames, times)):
        a, b = c.generate_events(f, t), n.generate_events(f, t)
        assert np.array_equal(a, b), f"frame {i}: {len(a)} vs {len(b)} events"
        assert np.array_equal(c.lp, n.lp) and np.array_equal(c.base, n.base), f"frame {i}: state differs"
        if i:
            (na, ta), (nb, tb) = c.net_counts(), n.net_counts()
            assert np.array_equal(na, nb) and ta == tb
        total += len(a)
    return total


@pytest.mark.parametrize("kw", CONFIGS, ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()) or "paper")
def test_c_kernel_gives_the_numpy_events_lp_and_base_bit_for_bit(kw):
    rng = np.random.default_rng(5)
    # large jumps (many sub-steps, both polarities) and small flicker
    frames = [rng.integers(0, 256, (36, 64)).astype(np.float32) for _ in range(6)]
    frames += [np.clip(frames[-1] + rng.integers(-3, 4, (36, 64)), 0, 255).astype(np.uint8) for _ in range(6)]
    assert assert_same_runs(frames, np.arange(12) / 30 + 0.5, 64, 36, **kw) > 1000


def test_c_kernel_equals_numpy_on_real_footage_with_the_paper_defaults():
    video = need(SHARED / "video" / "vtest.avi", "real pedestrian footage")
    cap = cv2.VideoCapture(str(video))
    frames = []
    while len(frames) < 15:
        ok, bgr = cap.read()
        assert ok
        frames.append(preprocess(bgr, 320, 180, np.uint8))
    cap.release()
    assert assert_same_runs(frames, np.arange(15) / 10, 320, 180) > 10_000


def test_float_frames_with_fractions_take_the_numpy_path_with_the_same_result():
    rng = np.random.default_rng(2)
    frames = [rng.uniform(0, 255, (20, 30)).astype(np.float32) for _ in range(5)]
    assert assert_same_runs(frames, np.arange(5) / 30, 30, 20) > 0


@pytest.mark.parametrize("bad", [np.nan, 256.0, -1.0, np.inf])
def test_out_of_range_frames_are_refused_on_the_c_path_too(bad):
    em = make_emulator(8, 4, kernel="c")
    frame = np.full((4, 8), 100, np.float32)
    frame[2, 3] = bad
    with pytest.raises(PedsnnError, match="frame 0: values must be finite and in 0..255"):
        em.generate_events(frame, 0.0)


def test_uint8_preprocess_gives_the_float_frame_values():
    bgr = np.random.default_rng(0).integers(0, 256, (90, 160, 3), dtype=np.uint8)
    g8, g32 = preprocess(bgr, 64, 36, np.uint8), preprocess(bgr, 64, 36)
    assert g8.dtype == np.uint8 and g32.dtype == np.float32 and np.array_equal(g8, g32)


def test_noise_draws_are_standard_normal_and_fixed_by_the_seed():
    a = draw_normal_f32(np.random.default_rng(9), (1001, 999))
    assert np.array_equal(a, draw_normal_f32(np.random.default_rng(9), (1001, 999)))
    assert abs(a.mean()) < 0.005 and abs(a.std() - 1) < 0.005
    from scipy import stats

    assert stats.kstest(a.ravel()[:200_000], "norm").pvalue > 1e-3


@pytest.mark.parametrize("n", [1, 7, 8, 100_001])
def test_c_box_muller_is_numpys_bit_for_bit_and_float64_exact_to_1e6(kernel, n):
    bits = np.random.default_rng(n).bit_generator.random_raw((n + 1) // 2)
    c, ref = np.empty(n, np.float32), np.empty(n, np.float32)
    kernel.normal_from_bits(bits, n, emulate._BOX_MULLER, c)
    emulate._box_muller_numpy(bits, n, ref)
    assert np.array_equal(c, ref)
    # the same transform in float64 with NumPy's own ln / sin / cos
    u = 1 - ((bits & 0xFFFFFFFF) >> 8) * 2.0 ** -24
    angle = 2 * np.pi * ((bits >> 32) >> 8) * 2.0 ** -24
    r = np.sqrt(-2 * np.log(u))
    exact = np.concatenate([r * np.sin(angle), r * np.cos(angle)])[:n]
    assert np.max(np.abs(c - exact)) < 1e-6


def test_unknown_kernel_is_refused():
    with pytest.raises(PedsnnError, match="kernel must be one of auto, c, numpy"):
        make_emulator(8, 4, kernel="gpu")


def test_v2e_without_low_pass_keeps_float32_state_on_the_numpy_path():
    assert make_emulator(8, 4, cutoff_hz=0.0).kernel == "numpy"  # auto: no error
    with pytest.raises(PedsnnError, match="kernel 'c' is not available: it needs float64 state"):
        make_emulator(8, 4, cutoff_hz=0.0, kernel="c")


def test_without_a_compiler_auto_falls_back_to_numpy_and_c_is_refused(tmp_path):
    code = ("from pedsnn.events import EventEmulator\n"
            "from pedsnn.errors import PedsnnError\n"
            "print(EventEmulator(8, 4).kernel)\n"
            "try:\n    EventEmulator(8, 4, kernel='c')\nexcept PedsnnError as e:\n    print(e)\n")
    env = dict(os.environ, PEDSNN_KERNEL_CACHE=str(tmp_path), CC="", PATH=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "numpy"
    assert "kernel 'c' is not available: RuntimeError: no C compiler found" in lines[1]
    assert not any(tmp_path.glob("*/*.so"))


def test_event_file_chunks_laid_out_in_c_are_numpys_bytes(monkeypatch):
    from pedsnn.events import io, kernel

    rng = np.random.default_rng(4)
    ev = np.zeros(3000, io.EVENT_DTYPE)
    ev["t"] = np.sort(rng.uniform(0, io.MAX_T_S, 3000))
    ev["t"][:4] = [0.0, 5e-7, 1.5e-6, 2.5e-6]  # microsecond ties round to even, as np.rint
    ev["x"], ev["y"] = rng.integers(0, 65536, 3000), rng.integers(0, 65536, 3000)
    ev["p"] = rng.choice([-1, 1], 3000)
    c = [io.column_chunk(ev[:n], 2048) for n in (2048, 700, 0)]
    monkeypatch.setattr(kernel, "load", lambda: None)
    for n, got in zip((2048, 700, 0), c):
        want = io.column_chunk(ev[:n], 2048)
        assert all(np.array_equal(a, b) for a, b in zip(got, want)), n


@pytest.mark.parametrize("field, value, message", [("p", 0, "event polarities must be"), ("t", np.nan, "event times must"),
                                                   ("t", -1.0, "event times must"), ("t", 1e5, "event times must")])
def test_event_file_chunks_refuse_bad_events_by_name(field, value, message):
    from pedsnn.events import io

    ev = np.zeros(10, io.EVENT_DTYPE)
    ev["p"] = 1
    ev[field][4] = value
    with pytest.raises(PedsnnError, match=f"run.h5: {message}"):
        io.column_chunk(ev, 16, "run.h5")


def test_pcg64_words_in_c_are_numpys_random_raw_and_leave_the_same_state():
    from pedsnn.events.emulate import random_words

    lib = need_emulator_kernel()
    for seed in (0, 12345, 2**63 + 7):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        for r in (a, b):  # a buffered 32-bit half word stays buffered
            r.integers(0, 10, dtype=np.uint32)
        for n in (0, 1, 5, 100_003):
            assert np.array_equal(random_words(a, n, lib), b.bit_generator.random_raw(n)), (seed, n)
            assert a.bit_generator.state == b.bit_generator.state
        assert a.random() == b.random() and a.integers(0, 10, dtype=np.uint32) == b.integers(0, 10, dtype=np.uint32)
    other = np.random.Generator(np.random.MT19937(3))  # not PCG64: NumPy's own words
    want = np.random.Generator(np.random.MT19937(3)).bit_generator.random_raw(9)
    assert np.array_equal(random_words(other, 9, lib), want)
