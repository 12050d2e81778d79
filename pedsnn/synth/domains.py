"""The three domains: how a rendered scene looks, and how it becomes events.

- `jaad`: dash-cam footage: seen through the windscreen (bonnet at the bottom), warmer and
  softer colours, vignette, JPEG artefacts, more camera vibration and more stops at kerbs;
  converted with the paper's v2e parameters and the empty-frame filter (docs/emulator.md#empty-filter).
- `carla_normal`: the clean rendering in clear daylight.
- `carla_adverse`: rain (streaks, darker, hazier) or fog (contrast falls with distance), by day
  or at night (low ambient light, headlights, street lamps, a long exposure that smears motion,
  black level and glare, sensor noise and shot-noise events); converted with the same emulator.

A `Look` supplies three hooks to the renderer: `background(img, depth)` (before the people and
cars are drawn; `depth` in metres per pixel), `shade(color, depth, emissive, lateral)` for each
drawn object (`lateral` = X/Z, how far off the optical axis it stands), and
`finish(img, t)` for frame-level effects. Its randomness is seeded per frame, so a sequence is
reproducible whatever order frames are made in.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..events.emulate import PAPER, EmulatorParams

# every adverse sequence has rain or fog, half of them at night: night alone, with the car's
# headlights on a dark street, is no harder for the network than clear daylight
ADVERSE_KINDS = ("night_rain", "rain", "fog", "night_fog")


@dataclass
class Look:
    name: str
    seed: int = 0
    fog: float = 0.0  # extinction per metre (contrast falls as exp(-fog * depth))
    fog_color: tuple = (185.0, 185.0, 185.0)
    gain: float = 1.0  # daylight level
    night: bool = False
    ambient: float = 1.0  # night: ambient light, headlight strength
    headlight: float = 0.0
    noise: float = 0.0  # sensor noise std (DN) per pixel and frame
    rain: int = 0  # streaks per frame
    rain_angle: float = 0.0
    exposure: float = 0.0  # night: share of the previous frame kept (a long exposure smears motion)
    black: float = 0.0  # night: sensor black level + glare added to every pixel (DN)
    dashcam: bool = False
    jpeg: int = 0
    grade: tuple = (1.0, 1.0, 1.0)
    emulator: EmulatorParams = PAPER  # the paper's v2e parameters
    empty_filter: bool = False

    # -- the renderer's hooks
    def light(self, depth, lateral=0.0):
        """Light falling on a surface at `depth` metres, `lateral` = X/Z off the axis."""
        if not self.night:
            return self.gain
        return self.ambient + self.headlight * _beam(lateral) / (1 + (np.asarray(depth) / 9.0) ** 2)

    def shade(self, color, depth, emissive=False, lateral=0.0):
        c = np.asarray(color, dtype=np.float64) * (1.0 if emissive else self.light(depth, lateral))
        if self.fog:
            a = 1 - np.exp(-self.fog * depth)
            c = c * (1 - a) + np.asarray(self.fog_color) * self.gain * a
        return tuple(float(v) for v in np.clip(c, 0, 255))

    def background(self, img, depth):
        if not (self.fog or self.night or self.gain != 1.0):
            return img
        out = img.astype(np.float32)
        d = np.minimum(depth, 1e4).astype(np.float32)
        if self.night:
            h, w = d.shape
            lateral = (np.arange(w) + 0.5 - w / 2) / (0.78 * w)  # X/Z of each column (f = 0.78 w)
            beam = _beam(lateral)[None, :].astype(np.float32)
            lit = self.ambient + self.headlight * beam / (1 + (d / 9.0) ** 2)
            lit[~np.isfinite(depth) | (depth > 1e3)] = self.ambient  # sky
            out *= lit[..., None]
        else:
            out *= self.gain
        if self.fog:
            a = (1 - np.exp(-self.fog * d))[..., None]
            out = out * (1 - a) + np.asarray(self.fog_color, np.float32) * self.gain * a
        return np.clip(out, 0, 255).astype(np.uint8)

    def lamp(self, img, uv, r):
        """A street lamp's head: a glow at night, nothing by day."""
        if self.night:
            u, v = uv
            cv2.circle(img, (int(u * 16), int(v * 16)), max(16, int(r * 3 * 16)), (120, 190, 230), -1, cv2.LINE_AA, 4)
            cv2.circle(img, (int(u * 16), int(v * 16)), max(16, int(r * 16)), (220, 245, 255), -1, cv2.LINE_AA, 4)

    def finish(self, img, t):
        rng = np.random.default_rng([self.seed, t])
        h, w = img.shape[:2]
        out = img
        if self.exposure:
            # frames come in order within a sequence; a frame asked for out of order gets no smear
            prev = getattr(self, "_prev", None)
            cur = img.astype(np.float32)
            if prev is not None and prev[0] == t - 1:
                cur = (1 - self.exposure) * cur + self.exposure * prev[1]
            self._prev = (t, cur)
            out = np.clip(cur + self.black, 0, 255).astype(np.uint8)
        if self.rain:
            out = self._rain(out, rng)
        if self.dashcam:
            out = self._dashcam(out)
        if self.noise:
            noisy = out.astype(np.float32) + rng.standard_normal((h, w, 1), np.float32) * self.noise
            out = np.clip(noisy, 0, 255).astype(np.uint8)
        if self.jpeg:
            ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg])
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        return out

    def _rain(self, img, rng):
        """Falling streaks: thin bright slanted lines, fresh positions every frame."""
        h, w = img.shape[:2]
        layer = np.zeros((h, w), np.uint8)
        n = self.rain
        x = rng.uniform(-0.1 * w, 1.1 * w, n)
        y = rng.uniform(-0.1 * h, h, n)
        ln = rng.uniform(0.03, 0.09, n) * h
        dx, dy = np.sin(self.rain_angle) * ln, np.cos(self.rain_angle) * ln
        pts = np.stack([x, y, x + dx, y + dy], 1) * 16
        for x0, y0, x1, y1 in pts.astype(np.int64):
            cv2.line(layer, (int(x0), int(y0)), (int(x1), int(y1)), 255, 1, cv2.LINE_AA, 4)
        a = layer.astype(np.float32)[..., None] / 255 * 0.3
        bright = 210.0 * (self.ambient + 0.3 if self.night else self.gain)
        return np.clip(img * (1 - a) + bright * a, 0, 255).astype(np.uint8)

    def _dashcam(self, img):
        h, w = img.shape[:2]
        if getattr(self, "_dash", None) is None or self._dash[0].shape[:2] != (h, w):
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
            r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
            gain = (1 - 0.28 * r2)[..., None] * np.asarray(self.grade, np.float32)
            # the bonnet: a dark curved band at the bottom, fixed to the camera
            hood = yy > h * (0.93 - 0.04 * (1 - ((xx - w / 2) / (w / 2)) ** 2))
            gain[hood] *= 0.15
            self._dash = (gain, np.where(hood, 18.0, 0.0).astype(np.float32)[..., None])
        gain, offset = self._dash
        out = np.clip(img * gain + offset, 0, 255).astype(np.uint8)
        return cv2.GaussianBlur(out, (0, 0), 0.6)


def _beam(lateral):
    """Headlight beam profile across the view (1 on the axis, ~0.7 at the kerb 6 m ahead)."""
    return np.exp(-((np.asarray(lateral) / 0.6) ** 2))


def sample_look(rng, domain, kind=None):
    """A domain's look for one sequence (for carla_adverse, `kind` picks the condition)."""
    seed = int(rng.integers(2**31))
    if domain == "jaad":
        grade = tuple(float(v) for v in np.array([0.88, 0.97, 1.06]) * rng.uniform(0.9, 1.1))
        return Look("jaad", seed, dashcam=True, jpeg=int(rng.integers(45, 80)), grade=grade, noise=0.8,
                    empty_filter=True)
    if domain == "carla_normal":
        return Look("clear", seed)
    kind = kind or str(rng.choice(ADVERSE_KINDS))
    look = Look(kind, seed)
    emu = {}  # changes to the paper's emulator parameters
    if "rain" in kind:
        look.rain = int(rng.integers(50, 100))
        look.rain_angle = float(rng.uniform(-0.35, 0.35))
        look.gain = float(rng.uniform(0.55, 0.75))
        look.fog, look.fog_color = float(rng.uniform(0.02, 0.05)), (150.0, 150.0, 150.0)
        emu["shot_noise_rate_hz"] = float(rng.uniform(0.5, 1.5))
    if "fog" in kind:
        look.fog = float(rng.uniform(0.08, 0.15))
        look.fog_color = tuple(float(v) for v in rng.uniform(170, 205) * np.ones(3))
        look.gain = float(rng.uniform(0.8, 1.0))
        emu["shot_noise_rate_hz"] = float(rng.uniform(0.3, 1.0))
    if "night" in kind:
        look.night = True
        look.ambient = float(rng.uniform(0.12, 0.20))
        look.headlight = float(rng.uniform(0.4, 0.7))
        look.noise = float(rng.uniform(2.0, 4.0))
        look.exposure = float(rng.uniform(0.4, 0.6))
        look.black = float(rng.uniform(20, 35))
        look.fog *= 0.5 if "rain" in kind else 0.7
        look.fog_color = (60.0, 60.0, 60.0)
        emu["shot_noise_rate_hz"] = float(rng.uniform(1.0, 3.0))
    look.emulator = EmulatorParams(**emu)
    return look
