"""`pad_mode: neutral`: conv1 reads frame - 127/255, so its zero padding is "no event" and a clip
without events drives every position of the border ring as the inside. Every path (reference,
training, eval, C++ kernels, streaming, ONNX) computes the same function; the energy block counts
conv1 on what it reads; the default stays the paper's zero padding."""

import copy

import numpy as np
import pytest
import torch
from helpers import need_kernels
from test_export_onnx_nir import save_checkpoint
from test_model_equivalence import clips, run_both

from pedsnn import config
from pedsnn.cli import main as cli
from pedsnn.errors import PedsnnError
from pedsnn.model import energy, export
from pedsnn.model.convann import ConvANN
from pedsnn.model.convsnn import NEUTRAL, ConvSNN
from pedsnn.model.registry import build_model
from pedsnn.model.stream import StreamingPredictor

pytestmark = pytest.mark.usefixtures("one_thread")


def model(pad_mode="neutral", backend="torch", seed=0):
    torch.manual_seed(seed)
    m = ConvSNN(backend=backend, pad_mode=pad_mode).double()
    with torch.no_grad():  # BN as after training (a shifted mean), so a constant input drives the layer
        for bn in (m.bn1, m.bn2, m.bn3, m.bn_fc):
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-0.2, 0.8)
            bn.running_mean.uniform_(-0.5, 0.5)
            bn.running_var.uniform_(0.5, 1.5)
    return m


@pytest.mark.parametrize("backend", ["torch", "cpp"])
@pytest.mark.parametrize("train", [True, False], ids=["train", "eval"])
def test_neutral_padding_fast_paths_compute_the_reference(train, backend):
    if backend == "cpp":
        need_kernels()
    fast = model(backend=backend)
    ref = copy.deepcopy(fast)
    d = run_both(fast, ref, clips(3, 4), train)
    assert d["logits"] <= 1e-10 and d["grads"] <= 1e-10 and d["buffers"] <= 1e-10, d
    with torch.no_grad():  # inference without autograd: the C++ eval kernels where they are built
        x = clips(4, 3)
        assert (fast.eval()(x) - ref.eval().forward_reference(x)).abs().max() <= 1e-10
    # and it is another function than the paper's padding on the same weights
    zero = copy.deepcopy(ref)
    zero.pad_mode = "zero"
    with torch.no_grad():
        assert (zero.eval()(x) - ref(x)).abs().max() > 1e-3


def lif1_map(m, x):
    spikes = {}
    with torch.no_grad():
        m.eval().forward_reference(x, spikes=spikes)
    return torch.stack(spikes["lif1"]).sum((0, 1))  # [16, 32, 32]: spikes per position over t and clips


def test_a_clip_without_events_drives_the_border_as_the_inside_only_with_neutral_padding():
    blank = torch.full((1, 5, 1, 64, 64), NEUTRAL, dtype=torch.float64)
    neutral, zero = lif1_map(model("neutral"), blank), lif1_map(model("zero"), blank)
    # neutral: every position of a channel gets the same current, so the same spikes
    assert torch.equal(neutral, neutral[:, :1, :1].expand_as(neutral))
    assert neutral.sum() > 0  # the BN shift alone makes some channels fire: the check is not vacuous
    # zero padding (same weights): the ring differs from the inside without a single event
    inner = zero[:, 1:-1, 1:-1]
    assert torch.equal(inner, inner[:, :1, :1].expand_as(inner))
    assert not torch.equal(zero, zero[:, 1:2, 1:2].expand_as(zero))


def test_the_energy_block_counts_conv1_on_the_centred_frame():
    m = model("neutral").float().eval()
    x = clips(4, 3).float()
    e = energy.block(m, x)
    assert e["pad_mode"] == "neutral"
    events = float((x != NEUTRAL).sum()) / x.numel()
    assert e["layers"]["conv1"]["input_nonzero"] == pytest.approx(events)  # only pixels with events
    assert e["layers"]["conv1"]["effective_macs"] == e["conv1_event_driven"]["effective_macs"]
    ring = e["border"]["conv2"]
    assert ring["ring_rate"] > 0 and ring["inner_rate"] > 0
    zero = energy.block(model("zero").float().eval(), x)
    nonzero = float((x != 0).sum()) / x.numel()  # 127/255 is not zero: all but the OFF pixels count
    assert zero["layers"]["conv1"]["input_nonzero"] == pytest.approx(nonzero) and nonzero > 2 * events


def test_streaming_and_the_ann_twin_read_the_centred_frame():
    m = model("neutral").float().eval()
    x = clips(1, 4).float()
    p = StreamingPredictor(m, T=4)
    out = [p.push(f[0].numpy()) for f in x[0]]
    with torch.no_grad():
        assert out[-1] == pytest.approx(float(torch.softmax(m(x), 1)[0, 1]), abs=1e-6)
    torch.manual_seed(0)
    ann = ConvANN(pad_mode="neutral").eval()
    zero = copy.deepcopy(ann)
    zero.pad_mode = "zero"
    with torch.no_grad():
        assert torch.allclose(ann(x), zero(x - NEUTRAL))


def test_onnx_export_subtracts_inside_the_graph(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    m = model("neutral", seed=3).float().eval()
    T = 3
    ckpt = save_checkpoint(m, tmp_path / "best.pt", T=T, pad_mode="neutral")
    assert cli(["export", str(ckpt), "--format", "onnx", "--out", str(tmp_path / "m.onnx")]) == 0
    x = clips(6, T).float()
    with torch.no_grad():
        ours = m(x).numpy()
    sess = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    assert np.abs(sess.run(None, {"clip": x.numpy()})[0] - ours).max() <= 1e-4
    # a NIR graph cannot subtract, so its metadata tells the user to feed the centred frame
    assert "feed this graph frame / 255 - 127/255" in export.describe(m, T, "nir")["input"]
    assert "127/255" not in export.describe(model("zero"), T, "nir")["input"]


def test_the_config_key_builds_the_model_and_is_refused_where_it_means_nothing():
    assert build_model(config.from_dict({})).pad_mode == "zero"  # the paper's
    assert build_model(config.from_dict({"pad_mode": "neutral"})).pad_mode == "neutral"
    assert build_model(config.from_dict({"model": "convann", "pad_mode": "neutral"})).pad_mode == "neutral"
    with pytest.raises(PedsnnError, match="pad_mode.*convsnn and convann"):
        config.from_dict({"model": "events-logreg", "pad_mode": "neutral"})
    with pytest.raises(PedsnnError, match="pad_mode.*zero, neutral"):
        config.from_dict({"pad_mode": "grey"})
