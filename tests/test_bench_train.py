import json

import pytest

from pedsnn.bench.train import bench_stream
from pedsnn.cli import main
from pedsnn.model import cpp


@pytest.mark.slow
def test_bench_train_and_stream_write_their_sections(tmp_path, capsys):
    out = tmp_path / "bench.json"
    out.write_text(json.dumps({"emulator": {"kept": True}}))
    assert main(["bench", "train", "stream", "--quick", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["emulator"] == {"kept": True}  # other sections are merged, not replaced
    t = r["train"]
    assert t["threads"] == 2 and t["batch"] == 32
    assert t["reference_clips_per_s"] > 0 and t["fast_clips_per_s"] > 0 and t["host_gflops_1thread"] > 0
    assert t["ratio"] == pytest.approx(t["fast_clips_per_s"] / t["reference_clips_per_s"], rel=1e-2)
    c = t["one_thread_cpu"]
    assert c["ratio"] == pytest.approx(c["fast_clips_per_cpu_s"] / c["reference_clips_per_cpu_s"], rel=1e-2)
    assert t["machine"]["kernel_variant"] in ("avx512", "avx2", "generic", "avx512-serial", "avx2-serial",
                                              "generic-serial")
    assert t["machine"]["torch_cpu_capability"] and "cpu_model" in t["machine"]
    assert set(t["float64_max_abs_diff"]) == {"logits", "grads", "bn_running_stats"}
    assert max(t["float64_max_abs_diff"].values()) <= 1e-10
    assert r["epoch_estimate_s"]["paper_scale_55710_clips"] == pytest.approx(55710 / t["fast_clips_per_s"], rel=1e-2)
    s = r["stream"]
    assert s["threads"] == 1 and s["frames_per_s"] > 0
    assert 0 < s["latency_ms_p50"] <= s["latency_ms_p99"]


def test_bench_stream_quick_shape():
    s = bench_stream(quick=True, n_frames=20)["stream"]
    assert set(s) >= {"frames_per_s", "latency_ms_p50", "latency_ms_p99", "threads", "spike_rates"}
    assert s["frames"] == 20 and len(s["frames_per_s_rounds"]) == 5
    assert s["baseline_torch_path_frames_per_s"] > 0
    assert s["ratio"] == pytest.approx(s["frames_per_s"] / s["baseline_torch_path_frames_per_s"], rel=1e-2)
    assert s["ratio_cpu"] == pytest.approx(s["frames_per_cpu_s"] / s["baseline_frames_per_cpu_s"], rel=1e-2)
    assert s["machine"]["kernel_variant"] == cpp.kernel_variant()
