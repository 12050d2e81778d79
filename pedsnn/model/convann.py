"""ConvANN: the Conv-SNN's layers with ReLU in place of LIF, the "same network without spikes"
baseline (docs/model.md).

Per frame on a Cx64x64 input (C = 1 for DVS frames, 3 for RGB):
    Conv(C->16, 3x3, pad 1, no bias) + BN2d + MaxPool 2 + ReLU -> 16x32x32
    Conv(16->32)                     + BN2d + MaxPool 2 + ReLU -> 32x16x16
    Conv(32->64)                     + BN2d + MaxPool 2 + ReLU -> 64x8x8
    flatten 4096 -> Linear(4096->256) + BN1d + ReLU -> Linear(256->2)
Logits = mean over t of the per-frame logits, as in the SNN; with C = 1 the parameters are those of
ConvSNN exactly (1,073,266, same names, same initialisation).

Without membrane state the T frames of a clip are independent samples, so all B*T frames run as
one batch and BN normalises over all of them (the SNN's BN normalises each timestep's batch).
"""

import torch
import torch.nn.functional as F

from .convsnn import PaperLayers, check_input

N_PARAMS = 1_073_266


class ConvANN(PaperLayers):
    """`forward(x [B, T, C, 64, 64] in 0..1) -> logits [B, 2]`; C = `in_channels`."""

    backend = "torch"  # what metrics.json records: plain torch layers, no C++ kernels

    def __init__(self, in_channels=1, pad_mode="zero"):
        super().__init__(in_channels, pad_mode)  # ConvSNN's layers and initialisation: they differ in the neuron only
        self.in_channels = int(in_channels)

    @classmethod
    def from_config(cls, cfg):
        return cls(in_channels=3 if cfg.input == "rgb" else 1, pad_mode=cfg.pad_mode)

    def forward(self, x):
        check_input(x, self.in_channels, type(self).__name__)
        B, T = x.shape[:2]
        # channels-last: oneDNN's CPU convolutions and BN are faster on it; same maths
        s = self.centre(x).reshape(B * T, *x.shape[2:]).contiguous(memory_format=torch.channels_last)
        for conv, bn in self.blocks():
            s = F.relu(F.max_pool2d(bn(conv(s)), 2))
        s = F.relu(self.bn_fc(self.fc1(s.flatten(1))))
        return self.fc_out(s).view(B, T, -1).mean(1)
