"""The optional C++ kernels (pedsnn/model/fused.py): silent fallback to the torch path when they
cannot be built, and where they apply."""

import warnings

import pytest
import torch

from pedsnn.model import fused
from pedsnn.model.convsnn import ConvSNN


pytestmark = pytest.mark.usefixtures("one_thread")


def test_build_failure_warns_once_and_training_uses_the_torch_path(monkeypatch, tmp_path):
    monkeypatch.setattr(fused, "_ext", None)
    monkeypatch.setattr(fused, "_failed", False)
    monkeypatch.setattr(fused, "SOURCE", tmp_path / "missing.cpp")  # as if no compiler could build it
    torch.manual_seed(0)
    m = ConvSNN().train()
    x = torch.rand(2, 3, 1, 64, 64)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(2):
            m(x).sum().backward()
    assert len([w for w in caught if "C++ kernels unavailable" in str(w.message)]) == 1
    assert not fused.usable(x)
    assert all(p.grad is not None for p in m.parameters())


def test_kernels_apply_only_to_cpu_float_without_autocast():
    if fused.extension() is None:
        pytest.skip("C++ kernels unavailable here (no compiler or ninja)")
    x = torch.rand(1, 1, 1, 64, 64)
    assert fused.usable(x) and fused.usable(x.double())
    assert not fused.usable(x.half())
    with torch.autocast("cpu", dtype=torch.bfloat16):  # the bf16 opt-in stays on the torch path
        assert not fused.usable(x)
