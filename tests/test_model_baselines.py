"""The baseline models (convann, rgbcnn, events-logreg): shapes, parameter counts, dense MACs,
a few training steps, the logistic regression's features and fit, and the config's model/input check."""

import numpy as np
import pytest
import torch

from pedsnn import config
from pedsnn.errors import PedsnnError
from pedsnn.model import logreg
from pedsnn.model.convann import ConvANN
from pedsnn.model.convsnn import ConvSNN
from pedsnn.model.macs import dense_macs_per_clip
from pedsnn.model.registry import build_model, input_shape
from pedsnn.model.rgbcnn import RGBCNN


def n_params(m):
    return sum(p.numel() for p in m.parameters() if p.requires_grad)


def test_convann_has_the_convsnn_layers_and_shapes(one_thread):
    ann, snn = ConvANN(), ConvSNN()
    assert n_params(ann) == n_params(snn) == 1_073_266
    assert {k: v.shape for k, v in ann.state_dict().items()} == {k: v.shape for k, v in snn.state_dict().items()}
    assert ann(torch.rand(3, 9, 1, 64, 64)).shape == (3, 2)
    with pytest.raises(ValueError, match=r"\[B, T, 1, 64, 64\]"):
        ann(torch.rand(3, 9, 3, 64, 64))


def test_rgbcnn_shapes_and_size(one_thread):
    m = RGBCNN()
    assert n_params(m) == 1_073_554  # ConvANN with 3 input channels: 288 more conv1 weights
    assert m(torch.rand(2, 9, 3, 64, 64)).shape == (2, 2)
    with pytest.raises(ValueError, match=r"\[B, T, 3, 64, 64\]"):
        m(torch.rand(2, 9, 1, 64, 64))


def test_convann_logits_are_the_mean_of_per_frame_logits(one_thread):
    m = ConvANN().eval()
    x = torch.rand(2, 4, 1, 64, 64)
    per_frame = torch.stack([m(x[:, t : t + 1]) for t in range(4)], 1)
    torch.testing.assert_close(m(x), per_frame.mean(1))


def test_dense_macs_per_clip_by_hand():
    # a 3x3 padding-1 conv on H x W: each output's in-bounds taps summed = (3H - 2)(3W - 2) per channel pair
    conv1 = 16 * 1 * 190 ** 2
    per_frame = conv1 + 32 * 16 * 94 ** 2 + 64 * 32 * 46 ** 2 + 4096 * 256 + 256 * 2
    assert dense_macs_per_clip(ConvANN(), (9, 1, 64, 64)) == 9 * per_frame
    assert dense_macs_per_clip(ConvSNN(), (9, 1, 64, 64)) == 9 * per_frame  # as if every neuron spiked
    assert dense_macs_per_clip(RGBCNN(), (9, 3, 64, 64)) == 9 * (per_frame + 2 * conv1)


@pytest.mark.parametrize("model, channels", [("convann", 1), ("rgbcnn", 3)])
def test_a_few_training_steps_reduce_the_loss(one_thread, model, channels):
    torch.manual_seed(0)
    cfg = config.from_dict({"model": model, "input": "rgb" if channels == 3 else "dvs", "T": 3})
    net = build_model(cfg)
    assert input_shape(cfg) == (3, channels, 64, 64)
    x, y = torch.rand(8, 3, channels, 64, 64), torch.tensor([0, 1] * 4)
    x[y == 1, :, :, :, 32:] *= 0.2  # a learnable difference between the classes
    opt = torch.optim.AdamW(net.parameters(), lr=5e-3)
    losses = []
    for _ in range(6):
        loss = torch.nn.functional.cross_entropy(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def moving_clip(T=9, dx=3, start=10):
    """A DVS clip [T, 1, 64, 64] in 0..1: an ON edge and an OFF edge of a square moving by dx."""
    x = np.full((T, 1, 64, 64), 127 / 255, np.float32)
    for t in range(T):
        c = start + dx * t
        x[t, 0, 20:40, c : c + 2] = 1.0
        x[t, 0, 20:40, c + 8 : c + 10] = 0.0
    return x


def test_logreg_features_count_events_and_follow_the_centroid():
    f = logreg.clip_features(torch.from_numpy(np.stack([moving_clip(dx=3), moving_clip(dx=0)])))
    T = 9
    assert f.shape == (2, logreg.n_features(T))
    np.testing.assert_allclose(f[0, :T], 40 / 4096)  # ON pixels per frame
    np.testing.assert_allclose(f[0, T : 2 * T], 40 / 4096)  # OFF pixels
    on_ratio, net_dx, net_dy, abs_dx, step_dx = f[:, 2 * T : 2 * T + 5].T
    np.testing.assert_allclose(on_ratio, 0.5)
    np.testing.assert_allclose(net_dx.numpy(), [8 * 3 / 64, 0], atol=1e-12)
    np.testing.assert_allclose(step_dx.numpy(), [3 / 64, 0], atol=1e-12)
    assert float(net_dy.abs().max()) < 1e-12 and abs_dx[0] == abs(net_dx[0])


def test_logreg_fits_and_predicts_through_forward():
    from pedsnn.data.datasets import ClipDataset

    rng = np.random.default_rng(0)
    frames = [np.clip(moving_clip(T=12, dx=int(d), start=int(s))[:, 0] * 255, 0, 255).astype(np.uint8)
              for d, s in zip([3, 0] * 10, rng.integers(4, 20, 20))]

    class Table:  # the four columns ClipDataset reads, one clip per sequence
        seq = np.arange(20)
        start = np.zeros(20, np.int64)
        label = np.array([1, 0] * 10)
        domain = np.array(["jaad"] * 20, dtype=object)

    ds = ClipDataset(frames, Table, np.arange(20), [f"s{i}" for i in range(20)], T=9)
    model = logreg.EventsLogReg(T=9)
    loss = logreg.fit(model, ds, class_weight=[1.0, 1.0], seed=0)
    assert loss < 0.3
    x = torch.stack([ds[i][0] for i in range(20)])
    logits = model(x)
    assert logits.shape == (20, 2) and logits.dtype == torch.float32
    assert (logits.argmax(1).numpy() == Table.label).all()
    state = model.state_dict()
    assert set(state) == {"mean", "scale", "coef", "intercept"}


def test_config_names_the_input_a_model_needs():
    with pytest.raises(PedsnnError) as e:
        config.from_dict({"model": "rgbcnn"})
    assert "--input rgb" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(PedsnnError, match="reads dvs frames"):
        config.from_dict({"model": "convann", "input": "rgb"})
    with pytest.raises(PedsnnError, match="must be one of"):
        config.from_dict({"model": "resnet"})
    assert config.from_dict({}).model == "convsnn" and config.from_dict({}).input == "dvs"
