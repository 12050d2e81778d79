"""One flat configuration whose defaults are the paper's values (docs/model.md#training).

`config/paper.yaml` lists the same values; a run loads a YAML file, applies command-line
overrides (`--lr 0.001`, `--protocol paper`), validates every key and type, and saves the
resolved config into its run directory. The names shared by every stage (domains, test splits)
live here too.
"""

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..errors import PedsnnError
from ..infra.atomic import atomic_path

PAPER_YAML = Path(__file__).parent / "paper.yaml"
DOMAINS = ("jaad", "carla_normal", "carla_adverse")
TEST_SPLITS = (*DOMAINS, "combined")  # the test splits of metrics.json: each domain, then all pooled
FRAME_SIZE = 64  # the network's input side: every frame is resized to 64x64 once, into the cache


@dataclass
class Config:
    # data roots (DVS-PedX layout), any of them optional
    jaad: str | None = None
    carla_normal: str | None = None
    carla_adverse: str | None = None
    cache_dir: str | None = None  # default: <run_dir>/../.cache or ~/.cache/pedsnn
    T: int = 9
    stride: int = 4
    # task (docs/data.md#clips): recognition (the paper's: is the pedestrian crossing in the clip?) or
    # intent (does the pedestrian start to cross within intent_horizon frames after the clip?)
    task: str = "recognition"
    intent_horizon: int = 30
    # input_crop (docs/data.md#crops): whole frames, or a square around the pedestrian's box
    # (sequences with a boxes.csv) of side crop_context x box height
    input_crop: str = "whole"
    crop_context: float = 1.5
    # protocol and split
    protocol: str = "grouped"  # grouped | paper
    jaad_split: str = "protocol"  # protocol | official (JAAD split_ids lists)
    jaad_split_ids: str | None = None  # folder with train.txt/val.txt/test.txt for jaad_split=official
    # JAAD task (docs/data.md#anticipation): recognition (clips of whole videos, the paper's) or anticipation
    # (per-pedestrian observations before the crossing event; needs jaad_annotations, official splits)
    jaad_task: str = "recognition"
    jaad_annotations: str | None = None  # JAAD root with annotations/, annotations_attributes/, split_ids/
    jaad_pedestrians: str = "beh"  # anticipation: beh (JAAD_beh) | all (JAAD_all)
    anticipation_obs: int = 16  # observed frames per sample
    anticipation_tte: list[int] = field(default_factory=lambda: [30, 60])  # frames from observation end to event
    anticipation_overlap: float = 0.8  # overlap of neighbouring observations (the benchmark's for JAAD)
    split: list[float] = field(default_factory=lambda: [0.70, 0.15, 0.15])
    # a fixed, independent test set (docs/data.md#test-data): a folder with one subfolder per domain
    # (as `pedsnn synth` writes); its clips are the test split of every seed, the roots give train and val
    test_data: str | None = None
    oversample_jaad: bool = True
    augment: bool = True
    augment_mode: str = "clip"  # clip (the paper: one draw per clip) | frame (an independent draw per frame)
    flip_p: float = 0.5
    brightness: list[float] = field(default_factory=lambda: [0.8, 1.2])
    crop: int = 56
    # model: which network (docs/model.md) and which frames it reads (DVS frames or the RGB beside them)
    model: str = "convsnn"  # convsnn | convann | rgbcnn | events-logreg | events-map-logreg
    input: str = "dvs"  # dvs | rgb
    tau: float = 2.0
    v_th: float = 0.5
    v_leak: float = 0.0
    surrogate_scale: float = 0.3
    backend: str = "auto"  # auto | reference | torch | cpp (model/backend.py; identical results)
    pool: str = "max"  # max (the paper's) | avg (exportable to NIR, which has no max pooling)
    conv_bias: bool = True  # false: convsnn's conv blocks without BN, so exported convs have no bias (Lava-dl)
    pad_mode: str = "zero"  # zero (the paper's) | neutral (conv1 reads frame - 127/255: its padding is "no event")
    # optimisation
    epochs: int = 15
    batch_size: int = 32
    lr: float = 5e-3
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    eps: float = 1e-8
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    class_weights: bool = True
    loss_norm: str = "weights"  # weights (PyTorch: weighted sum / sum of weights) | batch (the paper's eq.: / B)
    plateau_factor: float = 0.5
    plateau_patience: int = 2
    early_stop_patience: int = 5
    early_stop_delta: float = 0.001
    seed: int = 42
    workers: int = 2
    threads: int = 0  # torch intra-op threads in the main process; 0 = torch default
    device: str = "cpu"
    # evaluation
    bootstrap: int = 1000
    max_train_clips: int | None = None  # subsample the training split per epoch (quick runs)


CHOICES = {"protocol": ("grouped", "paper"), "jaad_split": ("protocol", "official"),
           "jaad_task": ("recognition", "anticipation"), "jaad_pedestrians": ("beh", "all"),
           "model": ("convsnn", "convann", "rgbcnn", "events-logreg", "events-map-logreg"), "input": ("dvs", "rgb"),
           "backend": ("auto", "reference", "torch", "cpp"), "pool": ("max", "avg"), "pad_mode": ("zero", "neutral"),
           "loss_norm": ("weights", "batch"),
           "augment_mode": ("clip", "frame"), "task": ("recognition", "intent"), "input_crop": ("whole", "pedestrian")}
# Which stage reads which key: each command offers as overrides only the keys it uses
# (pedsnn.cli.overrides). Every Config field is in exactly one group.
DATA_KEYS = (*DOMAINS, "cache_dir", "T", "stride", "task", "intent_horizon", "input_crop", "crop_context",
             "jaad_task", "jaad_annotations", "jaad_pedestrians", "anticipation_obs", "anticipation_tte",
             "anticipation_overlap", "protocol", "jaad_split", "jaad_split_ids", "split", "test_data", "seed")
MODEL_KEYS = ("model", "input", "tau", "v_th", "v_leak", "surrogate_scale", "pool", "conv_bias", "pad_mode")  # fixed by a checkpoint
TRAIN_KEYS = ("oversample_jaad", "augment", "augment_mode", "flip_p", "brightness", "crop", "epochs", "batch_size",
              "lr", "betas", "eps", "weight_decay", "grad_clip", "class_weights", "loss_norm", "plateau_factor",
              "plateau_patience", "early_stop_patience", "early_stop_delta", "max_train_clips")
EVAL_KEYS = ("bootstrap",)
RUNTIME_KEYS = ("backend", "workers", "threads", "device")  # how it runs, not what it computes
# the input each model reads (pedsnn.model.registry builds them)
MODEL_INPUTS = {"convsnn": "dvs", "convann": "dvs", "rgbcnn": "rgb", "events-logreg": "dvs", "events-map-logreg": "dvs"}
LEGACY = {"fast": ("backend", {True: "auto", False: "reference"})}  # old key: (new key, value map)


def field_types():
    hints = typing.get_type_hints(Config)
    return {f.name: hints[f.name] for f in dataclasses.fields(Config)}


def _coerce(key, value, tp):
    """Check `value` against the annotated type `tp`; ints are accepted for floats."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return None
        tp = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise PedsnnError(f"config key '{key}': expected a list, got {value!r}")
        return [_coerce(key, v, args[0]) for v in value]
    if tp is bool:
        if not isinstance(value, bool):
            raise PedsnnError(f"config key '{key}': expected true/false, got {value!r}")
        return value
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp is float and isinstance(value, str):  # YAML 1.1 reads "1e-3" as a string
        try:
            return float(value)
        except ValueError:
            pass
    if tp in (int, float, str) and (not isinstance(value, tp) or isinstance(value, bool)):
        raise PedsnnError(f"config key '{key}': expected {tp.__name__}, got {value!r}")
    return value


def validate(cfg: Config) -> Config:
    for k, choices in CHOICES.items():
        if choices and getattr(cfg, k) not in choices:
            raise PedsnnError(f"config key '{k}': must be one of {', '.join(choices)}, got {getattr(cfg, k)!r}")
    if MODEL_INPUTS[cfg.model] != cfg.input:
        need = MODEL_INPUTS[cfg.model]
        raise PedsnnError(f"config key 'input': model {cfg.model} reads {need} frames, got input {cfg.input!r}; "
                          f"pass --input {need}")
    if not cfg.conv_bias and cfg.model != "convsnn":
        raise PedsnnError(f"config key 'conv_bias': false is a convsnn option, model {cfg.model} has BN in its conv "
                          "blocks; drop --conv-bias or use --model convsnn")
    if cfg.pad_mode != "zero" and cfg.model not in ("convsnn", "convann"):
        raise PedsnnError(f"config key 'pad_mode': {cfg.pad_mode} is an option of the DVS networks convsnn and convann, "
                          f"not of {cfg.model}; drop --pad-mode")
    if cfg.pool != "max" and cfg.model != "convsnn":
        raise PedsnnError(f"config key 'pool': {cfg.pool} pooling is a convsnn option, model {cfg.model} max-pools; "
                          "drop --pool or use --model convsnn")
    if cfg.backend == "cpp" and (cfg.model != "convsnn" or cfg.pool != "max"):
        what = f"model {cfg.model} runs plain torch layers" if cfg.model != "convsnn" else \
            f"the C++ kernels do max pooling only, not pool: {cfg.pool}"
        raise PedsnnError(f"config key 'backend': cpp is the Conv-SNN's max-pooling kernels; {what}; "
                          "use --backend torch (or auto)")
    if cfg.input_crop != "whole" and cfg.input != "dvs":
        raise PedsnnError(f"config key 'input_crop': pedestrian crops are cut from the DVS frames, got input "
                          f"{cfg.input!r}; use --input-crop whole")
    if cfg.test_data and (cfg.jaad_split == "official" or cfg.jaad_task == "anticipation"):
        raise PedsnnError("config key 'test_data': a fixed test set replaces the test split, but the official JAAD "
                          "lists (jaad_split official, jaad_task anticipation) name their own; use one or the other")
    if len(cfg.split) != 3 or any(s <= 0 for s in cfg.split) or abs(sum(cfg.split) - 1) > 1e-6:
        raise PedsnnError(f"config key 'split': three positive ratios summing to 1, got {cfg.split}")
    for k in ("T", "stride", "epochs", "batch_size"):
        if getattr(cfg, k) < 1:
            raise PedsnnError(f"config key '{k}': must be >= 1, got {getattr(cfg, k)}")
    if not 0 < cfg.crop <= FRAME_SIZE:
        raise PedsnnError(f"config key 'crop': must be in 1..{FRAME_SIZE} (the {FRAME_SIZE}x{FRAME_SIZE} frame), got {cfg.crop}")
    for k, ok, allowed in RANGES:
        v = getattr(cfg, k)
        if v is not None and not ok(v):
            raise PedsnnError(f"config key '{k}': must be {allowed}, got {v!r}")
    return cfg


def _finite(v):
    return isinstance(v, (int, float)) and math.isfinite(v)


# (key, test, the allowed range as the error states it); checked before any data is touched
RANGES = (
    ("lr", lambda v: _finite(v) and v > 0, "a finite number > 0"),
    ("intent_horizon", lambda v: v >= 1, ">= 1 (frames)"),
    ("crop_context", lambda v: _finite(v) and v > 0, "a finite number > 0"),
    ("tau", lambda v: _finite(v) and v > 0, "a finite number > 0"),
    ("v_th", lambda v: _finite(v) and v > 0, "a finite number > 0"),
    ("v_leak", _finite, "a finite number"),
    ("surrogate_scale", lambda v: _finite(v) and v > 0, "a finite number > 0"),
    ("weight_decay", lambda v: _finite(v) and v >= 0, "a finite number >= 0"),
    ("betas", lambda v: len(v) == 2 and all(_finite(b) and 0 <= b < 1 for b in v), "two numbers in [0, 1)"),
    ("eps", lambda v: _finite(v) and v > 0, "a finite number > 0"),
    ("grad_clip", lambda v: _finite(v) and v > 0, "a finite number > 0"),
    ("plateau_factor", lambda v: _finite(v) and 0 < v < 1, "in (0, 1)"),
    ("plateau_patience", lambda v: v >= 0, ">= 0"),
    ("early_stop_patience", lambda v: v >= 1, ">= 1"),
    ("early_stop_delta", lambda v: _finite(v) and v >= 0, "a finite number >= 0"),
    ("flip_p", lambda v: _finite(v) and 0 <= v <= 1, "in [0, 1]"),
    ("brightness", lambda v: len(v) == 2 and all(_finite(b) and b > 0 for b in v) and v[0] <= v[1],
     "[lo, hi] with 0 < lo <= hi"),
    ("workers", lambda v: v >= 0, ">= 0"),
    ("threads", lambda v: v >= 0, ">= 0 (0: torch's default)"),
    ("bootstrap", lambda v: v >= 1, ">= 1"),
    ("max_train_clips", lambda v: v >= 1, ">= 1 (or null for all)"),
    ("anticipation_obs", lambda v: v >= 1, ">= 1"),
    ("anticipation_tte", lambda v: len(v) == 2 and 0 <= v[0] <= v[1], "[lo, hi] with 0 <= lo <= hi"),
    ("anticipation_overlap", lambda v: _finite(v) and 0 <= v < 1, "in [0, 1)"),
)


def from_dict(d: dict, base: Config | None = None, source: str = "config") -> Config:
    types = field_types()
    values = dataclasses.asdict(base or Config())
    d = dict(d or {})
    for old, (new, mapping) in LEGACY.items():  # configs saved by earlier versions
        if old in d:
            v = d.pop(old)
            if not isinstance(v, bool):
                raise PedsnnError(f"{source}: config key '{old}' (now '{new}'): expected true/false, got {v!r}")
            d.setdefault(new, mapping[v])
    if "frame_size" in d:  # a key of earlier versions, which only ever worked at 64
        if d.pop("frame_size") != FRAME_SIZE:
            raise PedsnnError(f"{source}: config key 'frame_size' is gone: the network's input is "
                              f"{FRAME_SIZE}x{FRAME_SIZE}")
    for k, v in d.items():
        if k not in types:
            raise PedsnnError(f"{source}: unknown config key '{k}'")
        values[k] = _coerce(k, v, types[k])
    return validate(Config(**values))


class UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last one
    silently, so a condition or a setting the user wrote would be dropped)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: PyYAML's own error follows
                break
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark, f"found the key {key!r} twice",
                    key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text):
    """YAML text -> Python objects, a key given twice in a mapping being an error (yaml.YAMLError)."""
    return yaml.load(text, Loader=UniqueKeyLoader)


def read_yaml(path, what="YAML file"):
    """The YAML document in `path` (every YAML file pedsnn reads comes through here): a missing file,
    invalid YAML or a key given twice is a one-line PedsnnError naming the file."""
    path = Path(path)
    try:
        return parse_yaml(path.read_text())
    except FileNotFoundError:
        raise PedsnnError(f"{path}: {what} not found") from None
    except UnicodeDecodeError:
        raise PedsnnError(f"{path}: not a text file, expected YAML") from None
    except yaml.YAMLError as e:
        raise PedsnnError(f"{path}: not valid YAML ({yaml_problem(e)})") from None


def yaml_problem(e):
    """A YAML error in a few words: where (line, column) and what."""
    mark = getattr(e, "problem_mark", None)
    if mark is not None and getattr(e, "problem", None):
        return f"line {mark.line + 1}, column {mark.column + 1}: {e.problem}"
    return " ".join(str(e).split())


def check_keys(d, source="config"):
    """Each key of the mapping `d` on its own: known, of its type, among its choices, in its range
    (what `from_dict` checks minus the rules between keys), so a sweep's base is checked up front."""
    if not isinstance(d, dict):
        raise PedsnnError(f"{source}: expected a mapping of config keys")
    types, ranges = field_types(), {k: (ok, allowed) for k, ok, allowed in RANGES}
    for k, v in d.items():
        if k in LEGACY or k == "frame_size":
            continue
        if k not in types:
            raise PedsnnError(f"{source}: unknown config key '{k}'")
        try:
            v = _coerce(k, v, types[k])
        except PedsnnError as e:
            raise PedsnnError(f"{source}: {e}") from None
        if k in CHOICES and v not in CHOICES[k]:
            raise PedsnnError(f"{source}: config key '{k}': must be one of {', '.join(CHOICES[k])}, got {v!r}")
        if k in ranges and v is not None and not ranges[k][0](v):
            raise PedsnnError(f"{source}: config key '{k}': must be {ranges[k][1]}, got {v!r}")


def load(path=None, overrides: dict | None = None) -> Config:
    """Load a YAML config (default: the shipped paper config) and apply overrides."""
    path = Path(path) if path else PAPER_YAML
    d = read_yaml(path, "config file") or {}
    if not isinstance(d, dict):
        raise PedsnnError(f"{path}: expected a mapping of config keys")
    cfg = from_dict(d, source=str(path))
    return from_dict(overrides or {}, base=cfg, source="command line")


PATH_KEYS = (*DOMAINS, "jaad_split_ids", "jaad_annotations", "test_data", "cache_dir")


def absolute_paths(cfg: Config) -> Config:
    """`cfg` with its data roots, split lists and cache folder as absolute paths (relative ones
    are taken from the working directory, as the run reads them), so a saved config.yaml still
    finds its data from anywhere."""
    return dataclasses.replace(cfg, **{k: str(Path(getattr(cfg, k)).expanduser().absolute())
                                       for k in PATH_KEYS if getattr(cfg, k)})


def data_roots(cfg: Config):
    """(role, path) of every folder the config reads data from, for `pedsnn.infra.paths.check_apart`."""
    return [(f"{k} data root", getattr(cfg, k)) for k in (*DOMAINS, "jaad_split_ids", "jaad_annotations", "test_data")]


def save(cfg: Config, path):
    with atomic_path(path) as tmp:
        Path(tmp).write_text(yaml.safe_dump(dataclasses.asdict(cfg), sort_keys=False))


HELP = {
    "jaad": "JAAD-domain root (DVS-PedX layout)", "carla_normal": "CARLA normal-weather root",
    "carla_adverse": "CARLA adverse-weather root", "cache_dir": "64x64 frame cache folder (null: beside the run)",
    "T": "frames per clip", "stride": "frames between clip starts",
    "task": "clip label: recognition (crossing in the clip, the paper's) or intent (starts to cross within "
            "intent_horizon frames after it; clips holding a crossing are left out)",
    "intent_horizon": "intent task: frames after a clip's last one in which a crossing onset makes it positive",
    "input_crop": "input frames: whole, or pedestrian (square crop around the box of boxes.csv, resized)",
    "crop_context": "pedestrian crop side as a multiple of the box height",
    "protocol": "split protocol: grouped (whole sequences) or paper (clip-level, leaky)",
    "jaad_split": "JAAD split: protocol, or official (JAAD split_ids lists)",
    "jaad_split_ids": "folder with the official train.txt/val.txt/test.txt", "split": "train/val/test ratios",
    "test_data": "fixed independent test set: a folder with jaad/, carla_normal/, carla_adverse/ whose clips are "
                 "the test split of every seed (the roots then give train and val only)",
    "jaad_task": "JAAD task: recognition (clips of whole videos, the paper's) or anticipation (per pedestrian, "
                 "before the crossing event)",
    "jaad_annotations": "JAAD root with annotations/, annotations_attributes/ and split_ids/ (jaad_task anticipation)",
    "jaad_pedestrians": "anticipation: beh (behavioural pedestrians, JAAD_beh) or all (JAAD_all)",
    "anticipation_obs": "anticipation: observed frames per sample",
    "anticipation_tte": "anticipation: [lo, hi] frames from the last observed frame to the event",
    "anticipation_overlap": "anticipation: overlap of neighbouring observations of one pedestrian",
    "oversample_jaad": "repeat JAAD training clips k = round(N_carla / N_jaad) times",
    "augment": "clip-consistent augmentation of JAAD training clips",
    "augment_mode": "augmentation draw: clip (one per clip, the paper) or frame (independent per frame)", "flip_p": "horizontal flip probability",
    "brightness": "brightness factor range [lo, hi]", "crop": "augmentation: side of the random crop of the 64x64 frame, resized back to 64",
    "model": "network: convsnn (the paper's), convann, rgbcnn, events-logreg or events-map-logreg (docs/model.md)",
    "input": "frames the model reads: dvs, or rgb (the RGB frames beside them; rgbcnn)",
    "tau": "LIF membrane time constant (steps)", "v_th": "LIF threshold", "v_leak": "LIF leak and reset potential",
    "surrogate_scale": "surrogate gradient peak", "backend": "implementation: auto, reference, torch or cpp",
    "pool": "convsnn's 2x2 pooling: max (the paper's) or avg (exportable to NIR; runs the torch backend)",
    "conv_bias": "convsnn's conv blocks with BN (true, the paper's) or without (false: the exported convs have "
                 "no bias, as Lava-dl / Loihi 2 asks; trains on the torch path)",
    "pad_mode": "what the first conv's zero padding means: zero (the paper's; beside 127/255 grey it is an OFF "
                "edge all round the frame) or neutral (conv1 reads frame - 127/255, so the padding is 'no event'; "
                "docs/model.md#padding)",
    "epochs": "maximum epochs", "batch_size": "clips per batch", "lr": "AdamW learning rate",
    "betas": "AdamW betas [b1, b2]", "eps": "AdamW epsilon", "weight_decay": "AdamW weight decay",
    "grad_clip": "gradient-norm clip", "class_weights": "weight the loss by w_c = N / (2 N_c)",
    "loss_norm": "weighted loss divided by the sum of weights (weights) or by the batch size (batch)",
    "plateau_factor": "ReduceLROnPlateau factor", "plateau_patience": "ReduceLROnPlateau patience (epochs)",
    "early_stop_patience": "epochs without val-accuracy gain before stopping",
    "early_stop_delta": "smallest val-accuracy gain that counts", "seed": "seed of splits, order and augmentation",
    "workers": "data-loader worker processes", "threads": "torch threads (0: torch's default)",
    "device": "cpu or cuda", "bootstrap": "bootstrap resamples for the confidence intervals",
    "max_train_clips": "training items drawn per epoch (null: all)",
}
