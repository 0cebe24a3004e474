"""A held-out family of DP-corner scenes, drawn by physics of its own (issue 11, round 2).

The corner matcher was developed on :mod:`mocks.dp_scene` and :mod:`mocks.dp_family`.
Tuning against a renderer teaches the matcher that renderer; this generator was written
without the matcher in view, and its figures are the honest estimate of how it does on
scenes it was not built with.  Every choice below differs from the development
renderer's (analytic Gaussian-CDF edges, cosine textures, Gaussian diffusion, radial
vignetting, white noise):

* **What lies under the plate** is a crop of a real photograph (the lead frame and the
  machined part of ``tests/data/external``, passed in by the caller), scaled 0.3-2.5x,
  turned at any angle, its contrast mapped down or inverted; procedural fallbacks when no
  photograph is given.
* **Films** are semi-transparent layers: what they transmit is blurred by their own
  scattering (0-3 px) and attenuated, over it their own texture: a real-image crop
  (band-passed), a triangle-wave prism grating, a hexagonal dot pattern, a 1/f
  (fractal) cloudiness or extrusion streaks; film corners may be rounded (0-20 px), some
  edges have a thin glint.
* **The plate** is a translucent diffuser: what lies under it seen through a two-scale
  scattering kernel (core 10-30 px, halo 40-120 px sigma), 5-40 % transmitted, over its
  own level, with a faint large-scale non-uniformity; its edge is defocused by a pillbox
  (disc aperture, radius 2-6 px), with a bevel highlight or a dark rim inside it, and it
  may cast a soft shadow on what lies beside it; dust specks and the odd fibre lie on it.
* **Light** falls off as a gradient across the field with a hot spot (not radially).
* **Optics**: lens blur growing toward the field's corners, sometimes a defocus disc, and
  a small perspective (skew of a few tenths of a degree, keystone).
* **Sensor**: Poisson-Gaussian noise with a fixed-pattern gain non-uniformity and row
  noise, a gamma curve, 8-bit quantisation, and on some cameras JPEG compression.

A :class:`Camera` (compression, gamma, noise model, lens) is shared by a teaching image
and the scenes taught from it, as on a line; everything else is new in every scene.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.  The plate's
interior is the quadrant between its local +x and +y directions (as in
:class:`mocks.dp_scene.CornerPose`).  The truth is the corner and the rotation of its arms
*after* the perspective (the mean of the two arms' rotations: a rigid template can do no
better when the skew turns them a little apart).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

WIDTH, HEIGHT = 2592, 1944
VERSION = 1          # bump when a change alters what a seed renders (the benchmark caches PNGs)


@dataclass(frozen=True)
class Camera:
    """What stays the same from the teaching image to the scenes taught from it.

    Attributes
    ----------
    jpeg_quality : int
        0 = lossless; else the JPEG quality the camera's images are stored with.
    gamma : float
        Output = 255 (signal / 255) ** (1 / gamma).
    read_sigma : float
        Read noise, gray levels (linear signal).
    shot_gain : float
        Shot noise: variance ``shot_gain * signal`` (gray levels).
    row_sigma : float
        Row-to-row offset noise, gray levels.
    prnu : float
        Fixed-pattern gain non-uniformity (relative std).
    lens_sigma_px : float
        Lens blur at the field's centre (Gaussian sigma).
    lens_corner_px : float
        Extra blur at the field's corners (grows with the squared radius).
    seed : int
        Seed of the fixed pattern.
    """

    jpeg_quality: int = 0
    gamma: float = 1.0
    read_sigma: float = 1.5
    shot_gain: float = 0.02
    row_sigma: float = 0.0
    prnu: float = 0.005
    lens_sigma_px: float = 0.6
    lens_corner_px: float = 0.8
    seed: int = 0


def draw_camera(rng: np.random.Generator) -> Camera:
    """A random camera of the family (half of them store JPEG)."""
    return Camera(jpeg_quality=int(rng.integers(72, 96)) if rng.random() < 0.5 else 0,
                  gamma=float(rng.uniform(1.0, 1.5)) if rng.random() < 0.5 else 1.0,
                  read_sigma=float(rng.uniform(0.7, 2.5)), shot_gain=float(rng.uniform(0.0, 0.06)),
                  row_sigma=float(rng.uniform(0.0, 0.6)), prnu=float(rng.uniform(0.0, 0.01)),
                  lens_sigma_px=float(rng.uniform(0.4, 1.1)), lens_corner_px=float(rng.uniform(0.0, 1.6)),
                  seed=int(rng.integers(2 ** 31 - 1)))


# -- textures (zero mean, about 1 peak to peak) ----------------------------------------
def _unit(t: np.ndarray) -> np.ndarray:
    t = t.astype(np.float32)
    lo, hi = np.percentile(t[::7, ::7], [1, 99])
    return (t - np.float32(0.5 * (lo + hi))) / np.float32(max(hi - lo, 1e-6))


def _field(rng, shape, scale_px: float, aniso: float = 1.0, angle_deg: float = 0.0) -> np.ndarray:
    """Smooth random field of grain ``scale_px`` (``aniso`` times longer along ``angle_deg``)."""
    h, w = shape
    d = int(math.hypot(h, w)) + 4
    sa, sb = max(scale_px * aniso, 1.0), max(scale_px, 1.0)
    small = rng.standard_normal((int(d / sb) + 4, int(d / sa) + 4)).astype(np.float32)
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    # output pixel (x, y) -> small-grid coordinates (along / sa, across / sb) about the centre
    M = np.array([[c / sa, s / sa, 0.0], [-s / sb, c / sb, 0.0]], np.float32)
    M[:, 2] = np.array([small.shape[1] / 2, small.shape[0] / 2]) - M[:, :2] @ np.array([w / 2, h / 2])
    return _unit(cv2.warpAffine(small, M, (w, h), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_REFLECT101))


def _fractal(rng, shape, beta: float, min_px: float) -> np.ndarray:
    """1/f**beta noise with nothing finer than ``min_px`` (built at a reduced size)."""
    h, w = shape
    f = max(1, int(min_px // 2))
    hs, ws = h // f + 1, w // f + 1
    fy = np.fft.fftfreq(hs)[:, None]
    fx = np.fft.rfftfreq(ws)[None, :]
    r = np.sqrt(fx * fx + fy * fy)
    amp = np.where(r > 0, np.maximum(r, 1.0 / max(hs, ws)) ** (-beta / 2.0), 0.0)
    amp *= np.exp(-(r * min_px / f) ** 2)
    spec = (rng.standard_normal(amp.shape) + 1j * rng.standard_normal(amp.shape)) * amp
    small = np.fft.irfft2(spec, s=(hs, ws)).astype(np.float32)
    return _unit(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w])


def _photo(rng, shape, photos, scale=(0.3, 2.5)) -> np.ndarray:
    """A crop of one of ``photos``, scaled, turned at any angle, maybe inverted."""
    h, w = shape
    src = photos[int(rng.integers(len(photos)))]
    sc = math.exp(rng.uniform(math.log(scale[0]), math.log(scale[1])))
    a = math.radians(rng.uniform(0, 360))
    c, s = math.cos(a), math.sin(a)
    ctr = np.array([rng.uniform(0.2, 0.8) * src.shape[1], rng.uniform(0.2, 0.8) * src.shape[0]])
    M = np.array([[c / sc, -s / sc, 0.0], [s / sc, c / sc, 0.0]], np.float32)
    M[:, 2] = ctr - M[:, :2] @ np.array([w / 2, h / 2])
    t = cv2.warpAffine(src, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                       borderMode=cv2.BORDER_REFLECT101)
    return _unit(-t if rng.random() < 0.3 else t)


def _grating(shape, pitch_px: float, angle_deg: float, duty: float) -> np.ndarray:
    """Triangle-wave prism lines (asymmetric by ``duty``), lines along ``angle_deg + 90``."""
    h, w = shape
    a = math.radians(angle_deg)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ph = np.mod((xx * math.cos(a) + yy * math.sin(a)) / np.float32(pitch_px), 1.0)
    return np.where(ph < duty, ph / duty, (1.0 - ph) / (1.0 - duty)).astype(np.float32) - 0.5


def _hexdots(shape, pitch_px: float, angle_deg: float, dot: float) -> np.ndarray:
    """Hexagonal light-guide dots: three cosines 60 deg apart, sharpened."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    acc = np.zeros((h, w), np.float32)
    k = np.float32(4.0 * math.pi / (math.sqrt(3.0) * pitch_px))
    for j in range(3):
        a = math.radians(angle_deg + 60.0 * j)
        acc += np.cos(k * (xx * math.cos(a) + yy * math.sin(a)))
    return _unit(np.exp((acc - 3.0) / np.float32(dot)))


def _film_texture(rng, shape, photos) -> tuple[str, np.ndarray]:
    kinds = ["grating", "hexdots", "fractal", "streaks"] + (["photo", "photo"] if photos else [])
    kind = kinds[int(rng.integers(len(kinds)))]
    if kind == "grating":
        t = _grating(shape, rng.uniform(3, 40), rng.uniform(0, 180), rng.uniform(0.2, 0.8))
    elif kind == "hexdots":
        t = _hexdots(shape, rng.uniform(5, 28), rng.uniform(0, 60), rng.uniform(0.3, 1.5))
    elif kind == "fractal":
        t = _fractal(rng, shape, rng.uniform(1.5, 3.0), rng.uniform(2, 12))
    elif kind == "streaks":
        t = _field(rng, shape, rng.uniform(1.0, 4.0), rng.uniform(8, 60), rng.uniform(0, 180))
    else:
        t = _photo(rng, shape, photos)
        if rng.random() < 0.5:     # band-passed: the fine structure of the photograph only
            t = _unit(t - cv2.GaussianBlur(t, (0, 0), rng.uniform(3, 12)))
    return kind, t


# -- geometry --------------------------------------------------------------------------
def _profile_lut(kind: str, width_px: float):
    """(d, coverage) samples of an edge's profile: 'gauss' (sigma) or 'disc' (radius)."""
    d = np.linspace(-4 * width_px - 2, 4 * width_px + 2, 801)
    if kind == "disc":
        r = max(width_px, 1e-3)
        x = np.clip(d / r, -1, 1)
        cov = 0.5 + (x * np.sqrt(1 - x * x) + np.arcsin(x)) / math.pi
    else:
        cov = 0.5 * (1 + np.array([math.erf(v / (math.sqrt(2) * max(width_px, 1e-3))) for v in d]))
    return d, cov


def _corner_frame(shape, x, y, angle_deg):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    a = math.radians(angle_deg)
    c, s = np.float32(math.cos(a)), np.float32(math.sin(a))
    dx, dy = xx - np.float32(x), yy - np.float32(y)
    return dx * c + dy * s, -dx * s + dy * c


def _inside_distance(u, v, round_px: float) -> np.ndarray:
    """Signed distance into the quadrant u >= 0, v >= 0 with its corner rounded (> 0 inside)."""
    r = np.float32(round_px)
    qx, qy = r - u, r - v
    out = np.sqrt(np.maximum(qx, 0) ** 2 + np.maximum(qy, 0) ** 2) + np.minimum(np.maximum(qx, qy), 0) - r
    return -out


def _coverage(dist, kind, width_px):
    d, cov = _profile_lut(kind, width_px)
    return np.interp(dist, d, cov).astype(np.float32)


def _blur(img, sigma):
    return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) if sigma > 0.05 else img


def _lowpass(img, sigma):
    """Gaussian blur of a large sigma, done at a quarter of the size."""
    h, w = img.shape
    small = cv2.resize(img, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / 4.0, borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _disc_blur(img, r_px):
    k = int(math.ceil(r_px))
    yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
    ker = np.clip(r_px + 0.5 - np.hypot(xx, yy), 0, 1).astype(np.float32)
    return cv2.filter2D(img, -1, ker / ker.sum(), borderType=cv2.BORDER_REFLECT)


def _homography(rng, shape):
    """A small perspective about the image centre: skew, scale, keystone."""
    h, w = shape
    sk1, sk2 = rng.uniform(-0.004, 0.004, 2)
    sc1, sc2 = rng.uniform(-0.002, 0.002, 2)
    p1, p2 = rng.uniform(-3e-6, 3e-6, 2)
    A = np.array([[1 + sc1, sk1, 0], [sk2, 1 + sc2, 0], [p1, p2, 1]])
    T = np.array([[1, 0, w / 2], [0, 1, h / 2], [0, 0, 1]])
    return T @ A @ np.linalg.inv(T)


def _map(Hm, x, y):
    q = Hm @ np.array([x, y, 1.0])
    return q[0] / q[2], q[1] / q[2]


def _mapped_pose(Hm, x, y, angle_deg):
    """The corner and the mean rotation of its two arms after the homography."""
    X, Y = _map(Hm, x, y)
    rot = []
    for da in (0.0, 90.0):
        a = math.radians(angle_deg + da)
        x2, y2 = _map(Hm, x + 100 * math.cos(a), y + 100 * math.sin(a))
        b = math.degrees(math.atan2(y2 - Y, x2 - X)) - (angle_deg + da)
        rot.append((b + 180) % 360 - 180)
    return X, Y, angle_deg + 0.5 * (rot[0] + rot[1])


# -- the scene -------------------------------------------------------------------------
def _outside_level(img, x, y, angle_deg):
    """Mean level in the bands 8-60 px beyond both arms along their first 300 px."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    t, d = np.meshgrid(np.linspace(-8, 300, 40), np.linspace(-60, -8, 6))
    u = np.concatenate([t.ravel(), d.ravel()])
    v = np.concatenate([d.ravel(), t.ravel()])
    px, py = x + c * u - s * v, y + s * u + c * v
    h, w = img.shape
    ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    return float(img[py[ok].astype(int), px[ok].astype(int)].mean()) if ok.any() else float(img.mean())


def _inside_level(img, x, y, angle_deg):
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    g = np.linspace(20, 200, 10)
    u, v = (q.ravel() for q in np.meshgrid(g, g))
    px, py = x + c * u - s * v, y + s * u + c * v
    h, w = img.shape
    ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    return float(img[py[ok].astype(int), px[ok].astype(int)].mean()) if ok.any() else float(img.mean())


def _module(rng, shape, photos, plate):
    """Fixture, the module's back plate with its pads and holes, in linear gray levels."""
    h, w = shape
    px, py, pa = plate
    fix = (_photo(rng, shape, photos, (0.5, 3.0)) if photos and rng.random() < 0.5
           else _fractal(rng, shape, rng.uniform(1.5, 2.5), 3.0))
    img = np.float32(rng.uniform(15, 80)) + fix * np.float32(rng.uniform(3, 25))
    # the back plate: its corner 80-700 px outside the plate's, turned +-3 deg
    a = math.radians(pa)
    du, dv = -rng.uniform(80, 700), -rng.uniform(80, 600)
    bx, by = px + math.cos(a) * du - math.sin(a) * dv, py + math.sin(a) * du + math.cos(a) * dv
    ba = pa + rng.uniform(-3, 3)
    u, v = _corner_frame(shape, bx, by, ba)
    cov = _coverage(_inside_distance(u, v, rng.uniform(0, 30)), "gauss", rng.uniform(0.4, 1.5))
    tex = _photo(rng, shape, photos) if photos and rng.random() < 0.7 else \
        _field(rng, shape, rng.uniform(1, 3), rng.uniform(5, 40), ba + rng.choice([0, 90]))
    metal = np.float32(rng.uniform(60, 170)) + tex * np.float32(rng.uniform(8, 70))
    layer = np.zeros(shape, np.float32)
    for _ in range(int(rng.integers(3, 14))):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        g = float(rng.choice([-1, 1]) * rng.uniform(8, 50))
        if rng.random() < 0.45:
            cv2.circle(layer, (int(cx * 16), int(cy * 16)), int(rng.uniform(4, 30) * 16), g, -1, cv2.LINE_AA, 4)
        else:   # pads, labels, slots: rounded rectangles up to a plate corner's size
            ww, hh = rng.uniform(20, 450), rng.uniform(10, 450)
            box = cv2.boxPoints(((cx, cy), (ww, hh), ba + rng.choice([0.0, 90.0]) + rng.uniform(-2, 2)))
            cv2.fillPoly(layer, [np.round(box * 16).astype(np.int32)], g, cv2.LINE_AA, 4)
    metal += _blur(layer, rng.uniform(0.5, 2.0))
    return img + cov * (metal - img)


def _films(rng, img, photos, plate, teach):
    shape = img.shape
    px, py, pa = plate
    a = math.radians(pa)
    near = rng.random() < 0.6
    n = int(rng.integers(1, 5))
    for k in range(n):
        if near and k == n - 1:     # the top film's corner 4-40 px outside the plate's
            r = rng.uniform(14 if teach else 4, 40)
            du, dv = (-r, rng.uniform(-r, r)) if rng.random() < 0.5 else (rng.uniform(-r, r), -r)
        else:
            du, dv = rng.uniform(-300, 250, 2)
            if teach and max(abs(du), abs(dv)) < 14:
                du -= 30
        fx, fy = px + math.cos(a) * du - math.sin(a) * dv, py + math.sin(a) * du + math.cos(a) * dv
        u, v = _corner_frame(shape, fx, fy, pa + rng.uniform(-3, 3))
        dist = _inside_distance(u, v, rng.uniform(0, 20) if rng.random() < 0.4 else 0.0)
        cov = _coverage(dist, "gauss", rng.uniform(0.4, 2.0))
        _, tex = _film_texture(rng, shape, photos)
        amp = math.exp(rng.uniform(math.log(2.0), math.log(30.0)))
        tex = _blur(tex, rng.uniform(0.0, 1.5)) * np.float32(amp)
        alpha = rng.uniform(0.2, 0.95)
        seen = _blur(img, rng.uniform(0.0, 3.0))
        film = (1 - np.float32(alpha)) * seen + np.float32(alpha) * (np.float32(rng.uniform(60, 220)) + tex)
        if rng.random() < 0.3:      # the cut edge catches the light (or shadows) in a thin line
            film += np.float32(rng.choice([-1, 1]) * rng.uniform(3, 15)) * \
                np.exp(-0.5 * (dist / np.float32(rng.uniform(0.6, 1.5))) ** 2).astype(np.float32)
        img = img + cov * (film - img)
    return img


def _plate(rng, img, plate):
    """The diffuser plate over ``img``: diffused, attenuated, its own level, edge, dust."""
    shape = img.shape
    px, py, pa = plate
    u, v = _corner_frame(shape, px, py, pa)
    dist = _inside_distance(u, v, 0.0)
    if rng.random() < 0.4:          # held above the stack: it shadows what lies beside it
        sh = rng.uniform(3, 20, 2)
        su, sv = _corner_frame(shape, px + sh[0] * rng.choice([-1, 1]), py + sh[1] * rng.choice([-1, 1]), pa)
        scov = _coverage(_inside_distance(su, sv, 0.0), "gauss", rng.uniform(3, 10))
        img = img * (1 - np.float32(rng.uniform(0.05, 0.25)) * scov)
    core, halo = rng.uniform(10, 30), rng.uniform(40, 120)
    wc = np.float32(rng.uniform(0.2, 0.7))
    diffused = wc * _lowpass(img, core) + (1 - wc) * _lowpass(img, halo)
    T = rng.uniform(0.05, 0.4)
    contrast = rng.choice([-1, 1]) * rng.uniform(10, 50)
    base = _outside_level(img, px, py, pa) + contrast - T * _inside_level(diffused, px, py, pa)
    val = np.float32(base) + np.float32(T) * diffused
    val += _fractal(rng, shape, 2.5, 40.0) * np.float32(rng.uniform(0.5, 3.0))
    if rng.random() < 0.7:          # a bevel highlight or a dark rim just inside the edge
        wb = rng.uniform(2, 8)
        val += np.float32(rng.choice([-1, 1]) * rng.uniform(3, 25)) * \
            np.clip(1.0 - dist / np.float32(wb), 0, 1).astype(np.float32)
    dust = np.zeros(shape, np.float32)
    n = int(rng.poisson(10))
    for _ in range(n):
        du, dv = rng.uniform(-20, 700, 2)
        cx, cy = px + math.cos(math.radians(pa)) * du - math.sin(math.radians(pa)) * dv, \
            py + math.sin(math.radians(pa)) * du + math.cos(math.radians(pa)) * dv
        cv2.circle(dust, (int(cx * 16), int(cy * 16)), max(1, int(rng.uniform(0.7, 3.0) * 16)),
                   float(rng.choice([-1, -1, 1]) * rng.uniform(4, 30)), -1, cv2.LINE_AA, 4)
    if rng.random() < 0.2:          # a fibre
        p0 = np.array([px, py]) + rng.uniform(30, 500, 2)
        pts = [p0 + t * rng.uniform(-1, 1, 2) * 120 + t * t * rng.uniform(-1, 1, 2) * 60 for t in np.linspace(0, 1, 12)]
        cv2.polylines(dust, [np.round(np.array(pts) * 16).astype(np.int32)], False,
                      float(rng.choice([-1, 1]) * rng.uniform(4, 15)), 1, cv2.LINE_AA, 4)
    R = rng.uniform(2, 6)
    val += _blur(dust, 0.5 * R)     # in the plate's plane: as defocused as its edge
    cov = _coverage(dist, "disc", R)
    return img + cov * (val - img)


def heldout_scene(seed: int, camera: Camera, photos=(), positive: bool = True, plate=None,
                  teach: bool = False, width: int = WIDTH, height: int = HEIGHT):
    """Render one scene of the held-out family.

    Parameters
    ----------
    seed : int
        Every random choice of the scene (deterministic given seed, camera and photos).
    camera : Camera
    photos : sequence of ndarray (h, w), float32 or uint8
        Real photographs whose crops become backgrounds and film textures (none:
        procedural textures only).
    positive : bool
        With the plate, or the same module without it.
    plate : (x, y, angle_deg), optional
        The plate's corner before the perspective (x right, y down, positive angle turns
        +x toward +y); default anywhere in the middle of the view, +-8 deg.
    teach : bool
        A teaching view: no film corner within 14 px of the plate's.
    width, height : int

    Returns
    -------
    image : ndarray of shape (height, width), uint8
    truth : (x, y, angle_deg) of the plate's corner in the image, or None for a negative
    """
    rng = np.random.default_rng(seed)
    shape = (int(height), int(width))
    photos = [np.asarray(p, np.float32) for p in photos]
    if plate is None:
        plate = (rng.uniform(0.28, 0.62) * width, rng.uniform(0.25, 0.65) * height, rng.uniform(-8, 8))
    plate = tuple(float(v) for v in plate)
    img = _module(rng, shape, photos, plate)
    img = _films(rng, img, photos, plate, teach)
    if positive:    # its own stream: a negative is the same scene without the plate
        img = _plate(np.random.default_rng([seed, 1]), img, plate)
    # light: a gradient across the field and a hot spot, the exposure
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    xn, yn = xx / np.float32(width) - 0.5, yy / np.float32(height) - 0.5
    hx, hy = rng.uniform(-0.4, 0.4, 2)
    light = 1 + np.float32(rng.uniform(-0.3, 0.3)) * xn + np.float32(rng.uniform(-0.3, 0.3)) * yn \
        + np.float32(rng.uniform(0, 0.2)) * np.exp(-((xn - hx) ** 2 + (yn - hy) ** 2) / np.float32(2 * rng.uniform(0.1, 0.35) ** 2))
    img = img * light * np.float32(rng.uniform(0.75, 1.2))
    Hm = _homography(rng, shape)
    img = cv2.warpPerspective(img, Hm, (shape[1], shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    truth = _mapped_pose(Hm, *plate) if positive else None
    img = _optics(rng, img, camera, xn, yn)
    return _sensor(rng, img, camera), truth


def _optics(rng, img, cam: Camera, xn, yn):
    """Lens blur growing with the squared field radius; sometimes a defocus disc."""
    r2 = (xn * xn + yn * yn) / np.float32(0.5)
    s0, s1 = cam.lens_sigma_px, cam.lens_sigma_px + cam.lens_corner_px
    a, b, c = _blur(img, s0), _blur(img, 0.5 * (s0 + s1)), _blur(img, s1)
    w = np.clip(2 * r2, 0, 2)
    out = np.where(w < 1, a + (b - a) * w, b + (c - b) * (w - 1)).astype(np.float32)
    if rng.random() < 0.25:
        out = _disc_blur(out, rng.uniform(0.7, 1.8))
    return out


def _sensor(rng, img, cam: Camera) -> np.ndarray:
    """Poisson-Gaussian noise, fixed-pattern gain, row noise, gamma, 8 bits, JPEG."""
    h, w = img.shape
    fixed = np.random.default_rng(cam.seed).standard_normal((h, w)).astype(np.float32)
    sig = np.maximum(img, 0) * (1 + np.float32(cam.prnu) * fixed)
    var = np.float32(cam.read_sigma ** 2) + np.float32(cam.shot_gain) * sig
    sig = sig + rng.standard_normal((h, w)).astype(np.float32) * np.sqrt(var)
    sig += rng.standard_normal((h, 1)).astype(np.float32) * np.float32(cam.row_sigma)
    if cam.gamma != 1.0:
        sig = np.float32(255) * (np.clip(sig, 0, 255) / np.float32(255)) ** np.float32(1 / cam.gamma)
    out = np.clip(np.rint(sig), 0, 255).astype(np.uint8)
    if cam.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(cam.jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out
