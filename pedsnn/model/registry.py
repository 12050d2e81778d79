"""The models behind the config key `model` (docs/model.md): built the same way for training and
for loading a checkpoint, from the run's config."""

from ..config import MODEL_INPUTS

MODELS = tuple(MODEL_INPUTS)


def build_model(cfg):
    """A fresh model of `cfg.model` (hyperparameters from cfg), in train mode."""
    if cfg.model == "convsnn":
        from .convsnn import ConvSNN

        return ConvSNN.from_config(cfg)
    if cfg.model == "convann":
        from .convann import ConvANN

        return ConvANN.from_config(cfg)
    if cfg.model == "rgbcnn":
        from .rgbcnn import RGBCNN

        return RGBCNN.from_config(cfg)
    if cfg.model == "events-logreg":
        from .logreg import EventsLogReg

        return EventsLogReg.from_config(cfg)
    raise ValueError(f"unknown model {cfg.model!r}")  # config validation names the choices first


def input_shape(cfg):
    """(T, channels, S, S) of one clip for `cfg`."""
    return (cfg.T, 3 if cfg.input == "rgb" else 1, cfg.frame_size, cfg.frame_size)


def is_trained_by_gradient(cfg):
    return cfg.model != "events-logreg"
