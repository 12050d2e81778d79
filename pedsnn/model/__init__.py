"""The Conv-SNN (docs/model.md#architecture): LIF neuron and surrogate (`lif`), the network (`convsnn`), streaming
inference (`stream`) and the benchmarks behind `pedsnn bench train|stream` (`bench`)."""

from .convsnn import N_PARAMS, ConvSNN
from .lif import SurrogateSpike, lif_step
from .stream import StreamingPredictor

__all__ = ["ConvSNN", "N_PARAMS", "StreamingPredictor", "SurrogateSpike", "lif_step"]
