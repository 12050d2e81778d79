"""RGBCNN: a frame CNN on the RGB clips beside the DVS clips (same sequences, T, clip indices).

It is ConvANN with three input channels (1,073,554 parameters): the layers, widths, BN, pooling
and the mean of the per-frame logits over t are those of the DVS networks, so an RGB-vs-DVS
difference comes from the input and not from the architecture.
"""

from .convann import ConvANN

N_PARAMS = 1_073_554


class RGBCNN(ConvANN):
    """`forward(x [B, T, 3, 64, 64] RGB in 0..1) -> logits [B, 2]`."""

    def __init__(self):
        super().__init__(in_channels=3)

    @classmethod
    def from_config(cls, cfg):
        return cls()
