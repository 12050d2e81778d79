"""DVS event emulator that computes what v2e's `EventEmulator` computes (docs/emulator.md), fast: C or NumPy.

Per pixel and frame (v2e, SensorsINI/v2e `v2ecore/emulator.py` + `emulator_utils.py`):

    L    = lin_log(I)                        float64 maths, rounded to 1e-8, stored as float32
    eps  = min(1, (I + 20)/275 * 2π f_c Δt)   float64
    lp   = (1 - eps) lp + eps L              float64 (lp starts at the first frame's L)
    base -= Δt * (rate r_pix (1 - 0.1 n)) θ_on   float32 leak term, n ~ N(0,1) fresh per frame
    diff = lp - base;  n_on = ⌊max(diff,0)/θ_on⌋,  n_off = ⌊max(-diff,0)/θ_off⌋   (Python-style floor division)
    base += n_on θ_on - n_off θ_off          float32 products added to the float64 base
    ts   = linspace(t_prev + Δt/N, t, N)     float32, N = the largest count of any pixel; event j of a pixel at ts[j]

The event times are those float32 sub-step times held exactly in float64 (`timestamps="float64"`
computes the sub-steps in float64 instead, for long clips); the last one is float32(t), which may
lie a hair after t: `render.interval_index` accounts for that.

The float32/float64 split above is v2e's, and it matters: doing everything in float32 changes a few
per-pixel counts on the v2e reference clip; doing it as above reproduces all of them.

Speed: the C kernel (`pedsnn.events.kernel`, `kernel="auto"`) does a frame's per-pixel maths in
one pass and writes the events straight into their array; without a compiler the NumPy path does
the same operations (256-entry look-up tables for an 8-bit frame, counts only where diff reaches a
threshold, each sub-step's pixels filtered from the previous one's instead of v2e's loop over every
pixel per sub-step). Both give the same bits. `threads=2` draws the next frame's noise in a
background thread. `pedsnn.events.reference` keeps the loop (in torch, the way v2e writes it); a
test proves all of them give identical events.

Shot noise and the refractory period follow v2e's current semantics (off by default): one uniform
draw per pixel per frame gives at most one ON and one OFF noise event, stamped with the frame's last
sub-step and resetting the pixel's memory to lp; the refractory filter runs only when the period is
longer than one sub-step and compares float32 times.

Differences from v2e, all deliberate:
- randomness comes from a NumPy generator (`seed`), not torch's global one, and the per-frame leak
  jitter is drawn by Box-Muller from its 64-bit words (N(0,1) to float32 precision; `draw_normal_f32`);
  so the same seed does not give v2e's numbers, only v2e's statistics;
- v2e's shuffle of the events sharing one timestamp is not done (events of a sub-step come ON
  first, then OFF, each in row-major order, as v2e builds them before shuffling);
- the first frame may have any time t_0 ≥ 0 (v2e measures the first Δt from 0 whatever t_0 is);
- equal or decreasing frame times are an error (v2e accepts equal times).
"""

import dataclasses
import math

import cv2
import numpy as np

from ..errors import PedsnnError
from . import kernel as _kernel

# bump when the events for the same input and parameters change (recorded in conversion manifests)
__version__ = "2"  # 2: the leak noise drawn from 64-bit words by float32 polynomials (draw_normal_f32)

# Events: t in seconds (float64), x, y, p = -1 (OFF) / +1 (ON). Read and written as ev["t"], ev["p"];
# the stored field names are t_s and p_sign ("t" and "p" are numpy titles, aliases), so that tools
# which take Tonic's t in µs and p in 0/1 (tonic.transforms.ToFrame, ... check that "t" and "p"
# are in dtype.names) refuse this array instead of silently making empty frames: give them
# pedsnn.events.tonic.to_tonic(events). Multi-field indexing by title (ev[["x", "p"]]) is not
# supported by numpy: index fields one at a time.
EVENT_DTYPE = np.dtype([(("t", "t_s"), "<f8"), ("x", "<u2"), ("y", "<u2"), (("p", "p_sign"), "i1")])
EVENT_FIELDS = ("t", "x", "y", "p")


def has_event_fields(events):
    """Whether `events` is a structured array with fields (or titles) t, x, y, p."""
    fields = getattr(getattr(events, "dtype", None), "fields", None) or {}
    return set(EVENT_FIELDS) <= set(fields)

LIN_LOG_THRESHOLD = 20.0
SHOT_NOISE_INTEN_FACTOR = 0.25  # v2e: shot noise rate at white is 0.25x the rate at black
_F32 = np.float32


def empty_events():
    return np.empty(0, EVENT_DTYPE)


def lin_log(x, threshold=LIN_LOG_THRESHOLD):
    """v2e's lin-log mapping of 0..255 intensities: linear below `threshold`, ln above, rounded to 1e-8.

    Computed in float64 and returned as float32, as v2e does (the rounding keeps 'add a threshold,
    subtract it again' exact, which v2e relies on for OFF events after ON events).
    """
    x = np.asarray(x, dtype=np.float64)
    f = (1.0 / threshold) * math.log(threshold)
    with np.errstate(divide="ignore"):
        y = np.where(x <= threshold, x * f, np.log(x))
    return (np.round(y * 1e8) / 1e8).astype(np.float32)


def paper_log(x):
    """The paper's literal log-luminance L = ln(I + 1e-3) (float64), for ablations only."""
    return np.log(np.asarray(x, dtype=np.float64) + 1e-3)


def preprocess(bgr, width, height, dtype=np.float32):
    """BGR uint8 frame -> grey 0..255 at (width, height), as v2e: INTER_AREA resize, then BGR2GRAY.
    float32 as v2e; dtype=np.uint8 gives the same values as they are (the emulator's fastest input)."""
    bgr = np.asarray(bgr)
    if bgr.dtype != np.uint8 or not (bgr.ndim == 2 or (bgr.ndim == 3 and bgr.shape[2] in (3, 4))):
        raise PedsnnError(f"preprocess: expected a BGR uint8 image (H, W, 3), got {bgr.dtype} {bgr.shape}")
    if int(width) < 1 or int(height) < 1:
        raise PedsnnError(f"preprocess: output size must be positive, got {width}x{height}")
    small = cv2.resize(bgr, (int(width), int(height)), interpolation=cv2.INTER_AREA)
    if small.ndim == 3:
        small = cv2.cvtColor(small, cv2.COLOR_BGRA2GRAY if small.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return small if dtype == np.uint8 else small.astype(dtype)


def torch_linspace_f32(start, end, steps):
    """torch.linspace(start, end, steps, dtype=float32) on CPU, bit for bit.

    torch computes step = (end - start)/(steps - 1) in float32 and then start + step*i for the first
    half and end - step*(steps-1-i) for the second, each as one fused multiply-add (one rounding).
    The float64 expression below is exact before its single rounding to float32 for any clip shorter
    than ~10^5 s, so it reproduces the fused result.
    """
    s, e = _F32(start), _F32(end)
    if steps == 1:
        return np.array([s], np.float32)
    step = np.float64((e - s) / _F32(steps - 1))
    i = np.arange(steps, dtype=np.float64)
    half = steps // 2
    out = np.empty(steps, np.float64)
    out[:half] = np.float64(s) + step * i[:half]
    out[half:] = np.float64(e) - step * (steps - 1 - i[half:])
    return out.astype(np.float32)


# --- random draws, shared with the reference implementation so both see the same numbers -----------

def draw_pixel_parameters(rng, shape, pos_thres, neg_thres, sigma_thres, leak_on, noise_rate_cov_decades):
    """Per-clip draws in v2e's order: θ_on, θ_off = max(0.01, N(θ, σ²)), then the leak-rate factor
    r_pix = 10^(cov · N(0,1)) (only when the leak is on). Arrays given for θ are used as given."""
    out = []
    for th in (pos_thres, neg_thres):
        if np.ndim(th) == 0 and sigma_thres > 0:
            z = rng.standard_normal(shape, dtype=np.float32)
            th = np.maximum(_F32(th) + _F32(sigma_thres) * z, _F32(0.01))
        else:
            th = np.broadcast_to(np.asarray(th, np.float32), shape).copy()
        out.append(th)
    rate = None
    if leak_on:
        z = rng.standard_normal(shape, dtype=np.float32)
        rate = np.exp(_F32(math.log(10) * noise_rate_cov_decades) * z)
    return out[0], out[1], rate


# Box-Muller's float32 constants, shared with the C kernel (passed to it, so both use these bits):
# ln's series in s = (m-1)/(m+1) (1/9 .. 1), sin's and cos's Taylor coefficients (highest first),
# ln 2, sqrt 2 and the angle step (π/2) 2^-22
_BOX_MULLER = np.array(
    [1 / 9, 1 / 7, 1 / 5, 1 / 3, 1.0]
    + [(-1) ** k / math.factorial(2 * k + 1) for k in range(6, 0, -1)]
    + [(-1) ** k / math.factorial(2 * k) for k in range(7, 0, -1)]
    + [math.log(2), math.sqrt(2), math.pi / 2 / 2 ** 22], np.float32)


def draw_normal_f32(rng, shape, out=None, kernel="auto"):
    """Standard normal float32 draws by the Box-Muller transform, one 64-bit word of `rng` per pair
    (24-bit uniforms; ln, sin and cos as float32 polynomials accurate to a few ulps, so the draws
    are N(0,1) to float32 precision). The leak needs one draw per pixel per frame: the C kernel
    (kernel "auto" where it builds, or "c") does them in one vectorised pass, 2x faster than NumPy's
    own float32 uniforms + log / sin / cos and 5x faster than its float32 ziggurat (960x540, side
    by side here); the NumPy twin (`_box_muller_numpy`, kernel "numpy" or no compiler) performs
    the same operations, so the draws are the same bits, but takes about 6x the C kernel's time."""
    n = int(np.prod(shape))
    m = (n + 1) // 2
    lib = _kernel.load() if kernel != "numpy" else None
    bits = random_words(rng, m, lib)
    z = np.empty(n, np.float32) if out is None else out.reshape(-1)
    if lib is not None:
        lib.normal_from_bits(bits, n, _BOX_MULLER, z)
    else:
        _box_muller_numpy(bits, n, z)
    return z.reshape(shape)


_MASK64 = (1 << 64) - 1


def random_words(rng, n, lib=None):
    """`rng.bit_generator.random_raw(n)`, the same words and the same state after; drawn by the C
    kernel `lib` (pcg64_words) when the generator is NumPy's PCG64 (default_rng's)."""
    bg = rng.bit_generator
    if lib is None or type(bg) is not np.random.PCG64:
        return bg.random_raw(n)
    st = bg.state
    pcg = st["state"]
    state = np.array([pcg["state"] >> 64, pcg["state"] & _MASK64], np.uint64)
    inc = np.array([pcg["inc"] >> 64, pcg["inc"] & _MASK64], np.uint64)
    out = np.empty(n, np.uint64)
    if not lib.pcg64_words(state, inc, n, out):  # a compiler without 128-bit integers
        return bg.random_raw(n)
    bg.state = {**st, "state": {"state": (int(state[0]) << 64) | int(state[1]), "inc": pcg["inc"]}}
    return out


def _box_muller_numpy(bits, n, z, chunk=16384):
    """csrc/emulate.c's normal_from_bits, operation for operation, in chunks of pairs that stay in
    the CPU cache (whole-frame temporaries made it 5x slower)."""
    m = len(bits)
    for lo in range(0, m, chunk):
        hi = min(lo + chunk, m)
        zs, zc = _box_muller_pairs(bits[lo:hi])
        z[lo:hi] = zs
        z[m + lo: m + min(hi, n - m)] = zc[: max(0, min(hi, n - m) - lo)]


def _box_muller_pairs(bits):
    """(r sin, r cos) of each word (selects and sign flips as bit operations, which give exactly
    the C ternaries' results)."""
    c, u32 = _BOX_MULLER, np.uint32
    words = bits.astype("<u8").view(np.uint32)  # low, high 32 bits of each word
    k1, k2 = words[0::2] >> u32(8), words[1::2] >> u32(8)
    u = _F32(1) - k1.astype(np.float32) * _F32(2.0 ** -24)
    b = u.view(u32)
    mb = (b & u32(0x7FFFFF)) | u32(0x3F800000)
    big = mb.view(np.float32) > c[19]
    mb -= big.astype(u32) << u32(23)  # mm * 0.5 where big: exact, mm is in [1, 2)
    mm = mb.view(np.float32)
    e = (b >> u32(23)).astype(np.int32) - 127 + big
    s = (mm - _F32(1)) / (mm + _F32(1))
    s2 = s * s
    p = np.full(len(bits), c[0], np.float32)
    for j in range(1, 5):
        p *= s2
        p += c[j]
    r = np.sqrt(_F32(-2) * (e.astype(np.float32) * c[18] + (_F32(2) * s) * p))
    phi = (k2 & u32(0x3FFFFF)).astype(np.float32) * c[20]
    x2 = phi * phi
    sp, cp = np.full(len(bits), c[5], np.float32), np.full(len(bits), c[11], np.float32)
    for poly, js in ((sp, range(6, 11)), (cp, range(12, 18))):
        for j in js:
            poly *= x2
            poly += c[j]
    S, C = ((sp * x2 + _F32(1)) * phi).view(u32), (cp * x2 + _F32(1)).view(u32)
    q = k2 >> u32(22)
    swap = np.negative(q & u32(1))  # all ones where the quadrant is odd
    sa, ca = S ^ ((S ^ C) & swap), C ^ ((C ^ S) & swap)
    sa ^= (q & u32(2)) << u32(30)  # negate (flip the sign bit) in quadrants 2, 3 ...
    ca ^= ((q + u32(1)) & u32(2)) << u32(30)  # ... and cos in quadrants 1, 2
    return r * sa.view(np.float32), r * ca.view(np.float32)


def draw_uniform_f32(rng, shape):
    return rng.random(shape, dtype=np.float32)


_NOISE_EXECUTOR = None


def _noise_executor():
    """One background thread per process for the emulators' noise draws (NumPy releases the GIL
    while it fills and transforms the arrays)."""
    global _NOISE_EXECUTOR
    if _NOISE_EXECUTOR is None:
        from concurrent.futures import ThreadPoolExecutor

        _NOISE_EXECUTOR = ThreadPoolExecutor(1, thread_name_prefix="pedsnn-noise")
    return _NOISE_EXECUTOR


def _floor_div_exact(a, b):
    """floor(a / b) for a >= b > 0, as torch.div(a, b, rounding_mode="floor") (Python's float //).

    Python's // is the exact floor of the real quotient; np.floor(a / b) is one too large when a / b
    rounds up to an integer. With b a float32 value and small counts n, n * b is exact in float64, so
    one comparison finds and fixes those cases (8x faster than np.floor_divide's fmod).
    """
    n = np.floor(a / b)
    b64 = b.astype(np.float64)
    n -= n * b64 > a
    return n.astype(np.int64)


def _check_number(name, value, minimum=0.0):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PedsnnError(f"EventEmulator: {name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < minimum:
        raise PedsnnError(f"EventEmulator: {name} must be a finite number >= {minimum}, got {value!r}")
    return v


MODELS = ("v2e", "paper")
KERNELS = ("auto", "c", "numpy")


@dataclasses.dataclass(frozen=True)
class EmulatorParams:
    """The emulator's parameters and their defaults: the paper's values, which are v2e's
    (thresholds in log intensity, rates in Hz). `model`: "v2e" or "paper" (the paper's literal
    formulas, for ablations)."""

    pos_thres: float = 0.15
    neg_thres: float = 0.15
    sigma_thres: float = 0.03
    cutoff_hz: float = 15.0
    leak_rate_hz: float = 0.01
    shot_noise_rate_hz: float = 0.0
    refractory_period_s: float = 0.0
    model: str = "v2e"

    def __post_init__(self):  # the emulator's own checks, before any work
        for f in dataclasses.fields(self):
            if f.name != "model":
                low = 1e-9 if f.name.endswith("_thres") and f.name != "sigma_thres" else 0.0
                object.__setattr__(self, f.name, _check_number(f.name, getattr(self, f.name), low))
        if self.model not in MODELS:
            raise PedsnnError(f"EventEmulator: model must be one of {', '.join(MODELS)}, got {self.model!r}")


PAPER = EmulatorParams()


class EventEmulator:
    """One instance per clip: feed it the clip's frames in time order with `generate_events`.

    params: EmulatorParams (nominal log-intensity thresholds, their spread, the low-pass cutoff,
    the leak and shot-noise rates, the refractory period, and `model`: "v2e", what v2e computes, or
    "paper", the paper's literal ln(I + 1e-3) and constant α = exp(-2π f_c Δt) low-pass, for
    ablations only). Per-pixel thresholds are drawn as max(0.01, N(θ, sigma_thres²)) from `seed`,
    or taken as given from `thresholds` = (pos, neg) arrays of shape (height, width).
    timestamps: "float32" (default: v2e's float32 linspace sub-step times, returned exactly as
    float64) or "float64" (the same sub-steps computed in float64, exact on long clips where float32
    resolution degrades: 2 µs at 30 s, 8 µs at 100 s).
    leak_jitter_fraction, noise_rate_cov_decades: v2e's leak-noise constants (0.1 and 0.1).
    threads: 2 draws the next frame's leak and shot noise in a background thread while this frame
    is processed (for one long clip on a free core); the same draws in the same order, so the events
    are identical to threads=1.
    kernel: "auto" (the C kernel, pedsnn.events.kernel, when it builds; else NumPy), "c" (an error
    if it does not build) or "numpy"; the events are bit-identical either way, only the speed differs.
    Attributes after construction: kernel ("c" or "numpy"), pos_thres / neg_thres (float32 per-pixel arrays), params (dict).
    """

    def __init__(self, width, height, params: EmulatorParams = PAPER, *, seed=None, thresholds=None,
                 leak_jitter_fraction=0.1, noise_rate_cov_decades=0.1, timestamps="float32", threads=1, kernel="auto"):
        if not (isinstance(width, (int, np.integer)) and isinstance(height, (int, np.integer))) \
                or width < 1 or height < 1 or width > 65535 or height > 65535:
            raise PedsnnError(f"EventEmulator: width and height must be integers in 1..65535, got {width}x{height}")
        if not isinstance(params, EmulatorParams):
            raise PedsnnError(f"EventEmulator: params must be an EmulatorParams, got {type(params).__name__}")
        if timestamps not in ("float32", "float64"):
            raise PedsnnError(f"EventEmulator: timestamps must be 'float32' or 'float64', got {timestamps!r}")
        self.width, self.height = int(width), int(height)
        shape = (self.height, self.width)
        pos_thres, neg_thres = params.pos_thres, params.neg_thres
        if thresholds is not None:
            pos_thres, neg_thres = thresholds
            for name, a in (("pos_thres", np.asarray(pos_thres)), ("neg_thres", np.asarray(neg_thres))):
                if a.shape != shape:
                    raise PedsnnError(f"EventEmulator: {name} array has shape {a.shape}, expected {shape}")
                if not np.issubdtype(a.dtype, np.floating) or not np.all(np.isfinite(a)) or np.any(a <= 0):
                    raise PedsnnError(f"EventEmulator: {name} array must hold finite positive floats")
        self.sigma_thres, self.cutoff_hz = params.sigma_thres, params.cutoff_hz
        self.leak_rate_hz, self.shot_noise_rate_hz = params.leak_rate_hz, params.shot_noise_rate_hz
        self.refractory_period_s = params.refractory_period_s
        self.leak_jitter_fraction = _check_number("leak_jitter_fraction", leak_jitter_fraction)
        self.noise_rate_cov_decades = _check_number("noise_rate_cov_decades", noise_rate_cov_decades)
        model = params.model
        self.model, self.timestamps, self.seed = model, timestamps, seed
        if threads not in (1, 2):
            raise PedsnnError(f"EventEmulator: threads must be 1 or 2, got {threads!r}")
        self.threads = threads
        if kernel not in KERNELS:
            raise PedsnnError(f"EventEmulator: kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")

        self._rng = np.random.default_rng(seed)
        self.pos_thres, self.neg_thres, self.noise_rate = draw_pixel_parameters(
            self._rng, shape, pos_thres, neg_thres, self.sigma_thres, self.leak_rate_hz > 0,
            self.noise_rate_cov_decades)
        # v2e's nominal thresholds scale the shot-noise probability (nominal / actual)
        self.pos_nominal = float(pos_thres) if np.ndim(pos_thres) == 0 else float(np.mean(self.pos_thres))
        self.neg_nominal = float(neg_thres) if np.ndim(neg_thres) == 0 else float(np.mean(self.neg_thres))
        # v2e keeps lp and base in float64 (its low-pass promotes them); without the low-pass (cutoff 0)
        # they stay float32, and so does all of its arithmetic on them
        self._dtype = np.float32 if (model == "v2e" and self.cutoff_hz == 0) else np.float64
        self._pos_flat, self._neg_flat = self.pos_thres.reshape(-1), self.neg_thres.reshape(-1)
        self._pos_div, self._neg_div = self._pos_flat.astype(self._dtype), self._neg_flat.astype(self._dtype)
        # a pixel fires ON iff diff >= θ_on (OFF iff diff <= -θ_off): only those are divided
        self._pos_cmp = self.pos_thres.astype(self._dtype)
        self._neg_cmp = -self.neg_thres.astype(self._dtype)
        if self.noise_rate is not None:
            self._leak_scale = _F32(self.leak_rate_hz) * self.noise_rate  # v2e: (rate * r_pix) * (1 - 0.1 n)
        self._leak_scale_flat = self._leak_scale.reshape(-1) if self.noise_rate is not None else np.zeros(1, np.float32)
        if self.shot_noise_rate_hz > 0:
            self._pos_pre_prob = (_F32(self.pos_nominal) / self._pos_flat).astype(np.float64)
            self._neg_pre_prob = (_F32(self.neg_nominal) / self._neg_flat).astype(np.float64)
        self._levels = np.arange(256, dtype=np.float64)
        self._log_lut = self._log(self._levels).astype(self._dtype)
        self.lp = self.base = None
        # per-frame work arrays, allocated once (fresh 4 MB arrays each frame cost page faults)
        self._buf_a = np.empty(shape, self._dtype)
        self._buf_b = np.empty(shape, self._dtype)
        self._diff = np.empty(shape, self._dtype)
        self._leak = [np.empty(shape, np.float32), np.empty(shape, np.float32)]  # two: one may be in the thread
        self._noise_next = None  # threads=2: the future of the next frame's noise draws
        self._counts = None  # the last interval's per-pixel event counts, for net_counts()
        self.t_previous = None
        self.frame_counter = 0
        self._timestamp_mem = None
        # the C kernel keeps lp and base in float64, which is every case but v2e's cutoff 0, and
        # indexes pixels with int32
        fits = self._dtype == np.float64 and self.width * self.height < 2**31
        self._lib = _kernel.load() if kernel != "numpy" and fits else None
        if kernel == "c" and self._lib is None:
            why = _kernel.build_error() or ("it needs float64 state (not the v2e model with cutoff_hz 0) and "
                                            "fewer than 2^31 pixels")
            raise PedsnnError(f"EventEmulator: kernel 'c' is not available: {why}")
        self.kernel = "c" if self._lib is not None else "numpy"
        if self._lib is not None:
            n = self.width * self.height
            self._c_lists = [np.empty(n, np.int32) for _ in range(4)]  # ON pixels, counts, OFF pixels, counts
            self._c_stats = np.empty(4, np.int64)

    @property
    def params(self):
        """The emulator parameters as plain values (for manifests)."""
        return {"width": self.width, "height": self.height, "pos_thres": self.pos_nominal,
                "neg_thres": self.neg_nominal, "sigma_thres": self.sigma_thres, "cutoff_hz": self.cutoff_hz,
                "leak_rate_hz": self.leak_rate_hz, "shot_noise_rate_hz": self.shot_noise_rate_hz,
                "refractory_period_s": self.refractory_period_s, "seed": self.seed,
                "leak_jitter_fraction": self.leak_jitter_fraction,
                "noise_rate_cov_decades": self.noise_rate_cov_decades, "model": self.model,
                "timestamps": self.timestamps}

    # --- photoreceptor -----------------------------------------------------------------------------

    def _log(self, v64):
        return lin_log(v64).astype(self._dtype) if self.model == "v2e" else paper_log(v64)

    def _lowpass_coefficients(self, v64, log64, dt):
        """(a, b) with lp_new = a*lp + b, elementwise over v64 (the intensities) and log64 (their L)."""
        if self.model == "v2e":
            tau = 1 / (math.pi * 2 * self.cutoff_hz)
            eps = np.minimum((v64 + 20) / 275.0 * (dt / tau), 1.0)  # v2e: inten01 * (Δt/τ), clamped
            return 1 - eps, eps * log64
        alpha = math.exp(-2 * math.pi * self.cutoff_hz * dt)
        return np.full_like(v64, alpha), (1 - alpha) * log64

    def _check_frame(self, frame, t):
        k = self.frame_counter
        frame = np.asarray(frame)
        if frame.ndim != 2:
            raise PedsnnError(f"frame {k}: expected a 2-D grey frame, got shape {frame.shape}")
        if frame.shape != (self.height, self.width):
            raise PedsnnError(f"frame {k}: size {frame.shape[1]}x{frame.shape[0]} differs from the "
                              f"emulator's {self.width}x{self.height} (frames of changing size)")
        if frame.dtype != np.uint8 and not np.issubdtype(frame.dtype, np.floating):
            raise PedsnnError(f"frame {k}: dtype {frame.dtype} is not a float 0..255 (or uint8) frame")
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise PedsnnError(f"frame {k}: timestamp {t!r} is not a number") from None
        if not math.isfinite(t) or t < 0:
            raise PedsnnError(f"frame {k}: timestamp {t} must be finite and >= 0")
        if self.t_previous is not None and t <= self.t_previous:
            raise PedsnnError(f"frame {k}: timestamp {t} s is not later than the previous frame's "
                              f"{self.t_previous} s (timestamps must increase)")
        return frame, t

    def _integer_frame(self, frame):
        """The frame as uint8 when it holds whole numbers 0..255 (then every per-pixel function is a
        LUT), else None after checking that its values are finite and in 0..255."""
        if frame.dtype == np.uint8:
            return np.ascontiguousarray(frame)
        if self._lib is not None and frame.dtype == np.float32 and frame.flags.c_contiguous:
            u = np.empty(frame.shape, np.uint8)
            if self._lib.to_u8(frame.size, frame.reshape(-1), u.reshape(-1)):
                return u
        with np.errstate(invalid="ignore"):
            u = frame.astype(np.uint8)
        if np.array_equal(u, frame):  # a value outside 0..255 (or NaN) never survives the cast
            return u
        lo, hi = frame.min(), frame.max()
        if not (lo >= 0 and hi <= 255):  # also catches NaN
            raise PedsnnError(f"frame {self.frame_counter}: values must be finite and in 0..255, got {lo}..{hi}")
        return None

    # --- main step ---------------------------------------------------------------------------------

    def generate_events(self, frame, t):
        """Events of the interval (t_previous, t] as an EVENT_DTYPE array sorted by time.

        frame: grey image (height, width), float 0..255 (as `preprocess` returns) or uint8.
        t: the frame's time in seconds (>= 0, increasing). The first frame only initialises.
        """
        frame, t = self._check_frame(frame, t)
        u8 = self._integer_frame(frame)
        self.frame_counter += 1
        v64 = None if u8 is not None else frame.astype(np.float64)
        if self.lp is None:  # first frame: memorise, no events
            self.lp = cv2.LUT(u8, self._log_lut) if u8 is not None else self._log(v64)
            self.base = self.lp.copy()
            self.t_previous = t
            if self.refractory_period_s > 0:
                mem_dtype = np.float32 if self.timestamps == "float32" else np.float64
                self._timestamp_mem = np.full(self.width * self.height, -mem_dtype(self.refractory_period_s), mem_dtype)
            self._submit_noise()
            self._counts = None
            return empty_events()

        dt = t - self.t_previous
        if self._noise_next is not None:
            z, shot_rand = self._noise_next.result()
        else:
            z, shot_rand = self._draw_noise(self._leak[self.frame_counter % 2])
        self._submit_noise()
        use_c = self._lib is not None and u8 is not None
        refractory = self.refractory_period_s > 0
        if use_c:  # one C pass; it also updates base unless a refractory filter may drop events
            idx_on, c_on, idx_off, c_off, n_events = self._step_c(u8, z, dt, update_base=not refractory)
        else:
            idx_on, c_on, idx_off, c_off = self._step_numpy(u8, v64, z, dt)
        n_steps = int(max(c_on.max(initial=0), c_off.max(initial=0)))
        ts = self._substep_times(self.t_previous, t, dt, max(n_steps, 1))

        if refractory and self.refractory_period_s > dt / max(n_steps, 1) and n_steps > 0:
            events, c_on, c_off = self._events_with_refractory(idx_on, c_on, idx_off, c_off, ts)
        elif use_c:
            events = np.empty(n_events, EVENT_DTYPE)
            self._lib.build_events(idx_on, c_on, len(idx_on), idx_off, c_off, len(idx_off), ts, n_steps,
                                   self.width, events, np.empty(n_steps + 1, np.int64))
        else:
            events = self._events(idx_on, c_on, idx_off, c_off, ts)

        base_flat = self.base.reshape(-1)
        if not use_c or refractory:
            base_flat[idx_on] += c_on.astype(np.float32) * self._pos_flat[idx_on]
            base_flat[idx_off] -= c_off.astype(np.float32) * self._neg_flat[idx_off]

        noise_on = noise_off = None
        if self.shot_noise_rate_hz > 0:
            noise_on, noise_off = self._shot_noise(u8, v64, dt, shot_rand)
            noise = self._make_events(np.concatenate([noise_on, noise_off]),
                                      np.zeros(len(noise_on) + len(noise_off), np.int64),
                                      np.repeat(np.array([1, -1], np.int8), [len(noise_on), len(noise_off)]),
                                      ts[-1:])
            events = np.concatenate([events, noise])
            lp_flat = self.lp.reshape(-1)
            base_flat[noise_on] = lp_flat[noise_on]  # a noise event resets the pixel's memory
            base_flat[noise_off] = lp_flat[noise_off]

        self._counts = (idx_on, c_on, idx_off, c_off, noise_on, noise_off, ts)
        self.t_previous = t
        return events

    def _step_numpy(self, u8, v64, z, dt):
        """Low-pass, leak and threshold counts with NumPy: (idx_on, c_on, idx_off, c_off); base is
        updated by the caller once the counts are final."""
        lp, base = self.lp, self.base
        if self.cutoff_hz > 0:
            if u8 is not None:
                a, b = self._lowpass_coefficients(self._levels, self._log_lut, dt)
                np.multiply(cv2.LUT(u8, a.astype(self._dtype), dst=self._buf_a), lp, out=lp)
                np.add(lp, cv2.LUT(u8, b.astype(self._dtype), dst=self._buf_b), out=lp)
            else:
                a, b = self._lowpass_coefficients(v64, self._log(v64), dt)
                np.multiply(a, lp, out=lp)
                np.add(lp, b, out=lp)
        else:
            lp[...] = cv2.LUT(u8, self._log_lut) if u8 is not None else self._log(v64)
        if z is not None:
            # v2e: delta_leak = Δt * (rate * r_pix * (1 - jitter * n)) * θ_on, all float32
            np.multiply(z, _F32(self.leak_jitter_fraction), out=z)
            np.subtract(_F32(1), z, out=z)
            np.multiply(self._leak_scale, z, out=z)
            np.multiply(z, _F32(dt), out=z)
            np.multiply(z, self.pos_thres, out=z)
            np.subtract(base, z, out=base)
        diff = np.subtract(lp, base, out=self._diff)
        idx_on = np.flatnonzero(diff >= self._pos_cmp)  # exactly the pixels with n_on >= 1
        idx_off = np.flatnonzero(diff <= self._neg_cmp)  # ... and with n_off >= 1
        diff_flat = diff.reshape(-1)
        c_on = _floor_div_exact(diff_flat[idx_on], self._pos_div[idx_on])
        c_off = _floor_div_exact(-diff_flat[idx_off], self._neg_div[idx_off])
        return idx_on, c_on, idx_off, c_off

    def _step_c(self, u8, z, dt, update_base):
        """`_step_numpy` in one C pass (int32 index and count views of reused buffers), + the event count."""
        if self.cutoff_hz > 0:
            a, b = self._lowpass_coefficients(self._levels, self._log_lut, dt)
        else:  # 0 * lp + L is L
            a, b = np.zeros(256), self._log_lut
        st, (io, co, jo, cf) = self._c_stats, self._c_lists
        self._lib.frame_step(u8.size, u8.reshape(-1), np.ascontiguousarray(a, np.float64),
                             np.ascontiguousarray(b, np.float64), self.lp.reshape(-1), self.base.reshape(-1),
                             None if z is None else z.ctypes.data, self._leak_scale_flat, self.leak_jitter_fraction,
                             dt, self._pos_flat, self._neg_flat,
                             int(update_base), io, co, jo, cf, st)
        n_on, n_off = int(st[0]), int(st[1])
        return io[:n_on], co[:n_on], jo[:n_off], cf[:n_off], int(st[3])

    def net_counts(self):
        """The last `generate_events` call's events per pixel, ON minus OFF (int32 [height, width]),
        and the earliest and latest time an event of it can have; None after the first frame.
        Rendering from these skips binning the events (pedsnn.events.render.source_frame_from_net)."""
        if self._counts is None:
            return None
        idx_on, c_on, idx_off, c_off, noise_on, noise_off, ts = self._counts
        net = np.zeros(self.width * self.height, np.int32)
        net[idx_on] += c_on.astype(np.int32)  # each index list holds a pixel once
        net[idx_off] -= c_off.astype(np.int32)
        if noise_on is not None:
            net[noise_on] += 1
            net[noise_off] -= 1
        return net.reshape(self.height, self.width), (float(ts.min()), float(ts.max()))

    def net_sign(self):
        """The sign of `net_counts()` (int8 [height, width]: 1, 0, -1) and the same time range,
        without building the counts: all a SOURCE frame needs (render.source_frame_from_sign)."""
        if self._counts is None:
            return None
        idx_on, c_on, idx_off, c_off, noise_on, _, ts = self._counts
        if noise_on is not None:  # a noise event may cancel a pixel's count
            net, span = self.net_counts()
            return np.sign(net).astype(np.int8), span
        sign = np.zeros(self.width * self.height, np.int8)
        sign[idx_on[c_on > 0]] = 1  # a pixel is ON or OFF, never both (a refractory filter may drop all)
        sign[idx_off[c_off > 0]] = -1
        return sign.reshape(self.height, self.width), (float(ts.min()), float(ts.max()))

    def _draw_noise(self, leak):
        """This frame's random draws, in v2e's order: the leak jitter's N(0,1) (into `leak`) and the
        shot-noise uniforms; None for those that are off."""
        z = rand = None
        if self.noise_rate is not None:
            z = draw_normal_f32(self._rng, leak.shape, out=leak, kernel=self.kernel)
        if self.shot_noise_rate_hz > 0:
            rand = draw_uniform_f32(self._rng, (self.height, self.width)).reshape(-1)
        return z, rand

    def _submit_noise(self):
        """threads=2: start drawing the next frame's noise (its buffer is not the one in use)."""
        self._noise_next = None
        if self.threads == 2 and (self.noise_rate is not None or self.shot_noise_rate_hz > 0):
            self._noise_next = _noise_executor().submit(self._draw_noise, self._leak[(self.frame_counter + 1) % 2])

    def _substep_times(self, t_prev, t, dt, n):
        if self.timestamps == "float32":
            return torch_linspace_f32(t_prev + dt / n, t, n).astype(np.float64)
        ts = t_prev + dt * np.arange(1, n + 1, dtype=np.float64) / n
        ts[-1] = t
        return ts

    def _make_events(self, pix, level, pol, ts):
        ev = np.empty(len(pix), EVENT_DTYPE)
        y, x = np.divmod(pix, self.width)
        ev["t"] = ts[level]
        ev["x"] = x
        ev["y"] = y
        ev["p"] = pol
        return ev

    def _events(self, idx_on, c_on, idx_off, c_off, ts):
        """All sub-steps at once. Sub-step j holds the pixels with count > j, ON then OFF, row-major.

        Sub-step 0 is every active pixel in that order; step j >= 1 is the pixels with count > j, found
        by filtering the pixels of step j - 1 (no sort: each step's pixels keep their order).
        """
        pix = np.concatenate([idx_on, idx_off])
        n0 = len(pix)
        if n0 == 0:
            return empty_events()
        cnt = np.concatenate([c_on, c_off])
        y0, x0 = np.divmod(pix, self.width)
        x0, y0 = x0.astype(np.uint16), y0.astype(np.uint16)
        p0 = np.repeat(np.array([1, -1], np.int8), [len(idx_on), len(idx_off)])
        multi = np.flatnonzero(cnt > 1)
        extra = cnt[multi] - 1
        n_extra = int(extra.sum())
        ev = np.empty(n0 + n_extra, EVENT_DTYPE)
        ev["t"][:n0] = ts[0]
        ev["x"][:n0], ev["y"][:n0], ev["p"][:n0] = x0, y0, p0
        if n_extra:
            # step j holds the pixels with extra >= j, in their order: filter the shrinking set
            parts, rep, ext = [], multi, extra
            for j in range(1, len(ts)):
                if j > 1:
                    keep = ext >= j
                    rep, ext = rep[keep], ext[keep]
                parts.append(rep)
            rep = np.concatenate(parts)
            per_step = [len(r) for r in parts]
            ev["t"][n0:] = np.repeat(ts[1:], per_step)
            ev["x"][n0:], ev["y"][n0:], ev["p"][n0:] = x0[rep], y0[rep], p0[rep]
        return ev

    def _events_with_refractory(self, idx_on, c_on, idx_off, c_off, ts):
        """v2e's refractory filter: a sub-step event passes only if its time minus the pixel's last
        event time exceeds the period (float32). Sequential per pixel, so loop over the sub-steps,
        but only over the active pixels."""
        mem = self._timestamp_mem
        refr = mem.dtype.type(self.refractory_period_s)
        ts32 = ts.astype(mem.dtype)
        fin = [np.zeros(len(idx_on), np.int64), np.zeros(len(idx_off), np.int64)]
        pix_l, lev_l, pol_l = [], [], []
        for j in range(len(ts)):
            for k, (idx, cnt, sign) in enumerate(((idx_on, c_on, 1), (idx_off, c_off, -1))):
                pos = np.flatnonzero(cnt > j)
                ok = (ts32[j] - mem[idx[pos]]) > refr
                pos = pos[ok]
                fin[k][pos] += 1
                mem[idx[pos]] = ts32[j]
                pix_l.append(idx[pos])
                lev_l.append(np.full(len(pos), j, np.int64))
                pol_l.append(np.full(len(pos), sign, np.int8))
        events = self._make_events(np.concatenate(pix_l), np.concatenate(lev_l), np.concatenate(pol_l), ts)
        return events, fin[0], fin[1]

    def _shot_noise(self, u8, v64, dt, rand):
        """v2e's shot noise: one uniform draw per pixel per frame; ON if it exceeds 1 - p_on, OFF if
        below p_off, with p = (rate/2) Δt (1 - 0.75 inten01) · nominal/actual threshold."""
        c = (self.shot_noise_rate_hz / 2) * dt
        if u8 is not None:
            factor = cv2.LUT(u8, c * ((SHOT_NOISE_INTEN_FACTOR - 1) * ((self._levels + 20) / 275.0) + 1))
        else:
            factor = c * ((SHOT_NOISE_INTEN_FACTOR - 1) * ((v64 + 20) / 275.0) + 1)
        factor = factor.reshape(-1)
        on = np.flatnonzero(rand > 1 - factor * self._pos_pre_prob)
        off = np.flatnonzero(rand < factor * self._neg_pre_prob)
        return on, off
