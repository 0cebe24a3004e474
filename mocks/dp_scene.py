"""Renderer of diffuser-plate (DP) corner scenes with ground truth.

A camera of the DP station sees one corner region of a backlight module
(BLM): the metal back plate (with stamped holes and ribs) on a dark fixture,
2-4 stacked optical films (prism lines, dot patterns, speckle) whose corners lie
a little inside the back plate's corner, and -- when the robot holds one over
the module -- the diffuser plate (DP): a homogeneous, texture-less diffuser
through which what lies beneath is seen heavily blurred and attenuated, with
a low plate-to-film contrast of either sign and soft edges (the plate is held
above the focus plane).  Vignetting, lightness gain/offset and sensor noise
complete the picture.

Edges are analytic: a straight edge of a part is the half-plane ``u >= 0`` in
the part's corner frame, rendered as ``Phi(u / s)`` with ``s`` the blur
(Gaussian PSF combined with the pixel's box).  The profile is symmetric, so the
50 % crossing lies exactly on the true edge (sub-pixel fidelity well below
0.1 px).  Pixel centres are at integer coordinates (OpenCV convention).

Image frame: x right, y down, in pixels; a positive angle turns +x toward +y.
A :class:`CornerPose` names a part's corner point; the part's interior is the
quadrant spanned by the direction ``angle_deg`` (its local +x) and
``angle_deg + 90`` (its local +y).

Simulated cameras that render each grab should build a scene once with
:func:`random_dp_scene` (films and features stay put) and then
``dataclasses.replace(scene, plate=..., seed=...)`` per grab.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 2592, 1944
_LOGISTIC_K = 1.702  # logistic(1.702 x) ~ standard normal CDF (symmetric)


@dataclass
class CornerPose:
    """A part's corner in the image (x right, y down; positive angle turns +x toward +y).

    Attributes
    ----------
    x_px, y_px : float
        The corner point, pixels (pixel centres at integers).
    angle_deg : float
        Direction of the part's local +x edge; its local +y edge is at
        ``angle_deg + 90``.  The interior is the quadrant between them.
    """

    x_px: float
    y_px: float
    angle_deg: float = 0.0


@dataclass
class FilmLayer:
    """One optical film of the stack (bottom first in :attr:`DpScene.films`).

    Attributes
    ----------
    pose : CornerPose
        The film's corner.
    texture : str
        ``'prism'`` (lines along the local y edge), ``'dots'`` (light-guide dot
        grid), ``'speckle'`` (diffuser film, fine grain), ``'mottle'`` (a faint,
        low-frequency cloudiness of grain ``period_px``) or ``'plain'``.
    gray : float
        Mean gray level (0..255 before gain).
    texture_amp : float
        Peak-to-peak texture amplitude in gray levels (before blur).
    period_px : float
        Texture period (prism pitch, dot pitch, speckle grain), pixels.
    alpha : float
        Opacity of the film over what lies beneath (0..1): a thin film shows what
        lies under it sharply, attenuated by ``1 - alpha``.
    texture_angle_deg : float
        Prism lines and dot rows turned by this angle within the film (x right,
        y down, positive turns +x toward +y); 0 = along the film's edges.
    """

    pose: CornerPose
    texture: str = "plain"
    gray: float = 180.0
    texture_amp: float = 10.0
    period_px: float = 8.0
    alpha: float = 0.9
    texture_angle_deg: float = 0.0


@dataclass
class StampedFeature:
    """A stamped hole (dark) or rib (bright) of the back plate, in BLM coordinates.

    ``u_px, v_px`` are along the BLM's local +x and +y from its corner; ``w_px, h_px``
    the size; ``gray_delta`` the gray change; ``kind`` ``'hole'`` (ellipse) or ``'rib'``.
    """

    u_px: float
    v_px: float
    w_px: float
    h_px: float
    gray_delta: float
    kind: str = "hole"


@dataclass
class DpScene:
    """Everything that determines one rendered DP-corner image.

    Rendering is deterministic given the scene (its ``seed`` drives the noise
    and the speckle textures).  Gray levels are 0..255 before gain/offset.

    The last four fields default to the first renderer's behaviour (the simulated
    cell's render cache, :mod:`mocks.world_render`, draws only that):
    ``plate_contrast`` (gray levels, signed; None = ``plate_gray`` as given) sets the
    plate's level to the mean level just outside its corner plus this contrast;
    ``plate_mottle`` is the peak-to-peak amplitude of the plate's own faint
    cloudiness of grain ``plate_mottle_px`` (a real diffuser is not perfectly
    uniform); ``shot_noise`` adds signal-dependent sensor noise, variance
    ``shot_noise * gray`` on top of ``noise_sigma ** 2``; ``fixture_features`` are
    drawn on the fixture around the module (``u_px, v_px`` in image pixels, gray
    change from ``background_gray``).
    """

    blm: CornerPose
    films: list[FilmLayer] = field(default_factory=list)
    plate: CornerPose | None = None
    width: int = WIDTH
    height: int = HEIGHT
    background_gray: float = 45.0
    blm_gray: float = 120.0
    blm_texture_amp: float = 4.0
    features: list[StampedFeature] = field(default_factory=list)
    plate_gray: float = 170.0
    plate_transmission: float = 0.2
    plate_diffusion_px: float = 30.0
    plate_roughness: float = 1.0
    plate_shading: float = 0.0
    plate_edge_blur_px: float = 1.5
    edge_blur_px: float = 0.7
    vignetting: float = 0.1
    gain: float = 1.0
    offset: float = 0.0
    noise_sigma: float = 2.0
    difficulty: str = "custom"
    seed: int = 0
    plate_contrast: float | None = None
    plate_mottle: float = 0.0
    plate_mottle_px: float = 8.0
    shot_noise: float = 0.0
    fixture_features: list[StampedFeature] = field(default_factory=list)

    @property
    def top_film_gray(self) -> float:
        return self.films[-1].gray if self.films else self.blm_gray

    @property
    def contrast_sign(self) -> int:
        """+1 when the plate is brighter than the top film, -1 when darker."""
        return 1 if self.plate_gray >= self.top_film_gray else -1

    @property
    def distractors(self) -> list[CornerPose]:
        """Corners with the plate's shape that are not the plate: films and BLM."""
        return [f.pose for f in self.films] + [self.blm]


# -- geometry helpers ---------------------------------------------------------
@functools.lru_cache(maxsize=2)
def _grid(w: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs = np.arange(w, dtype=np.float32)
    ys = np.arange(h, dtype=np.float32)
    X, Y = np.meshgrid(xs, ys)
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    R2 = ((X - cx) ** 2 + (Y - cy) ** 2) / np.float32(cx * cx + cy * cy)
    for a in (X, Y, R2):
        a.setflags(write=False)
    return X, Y, R2


def _local(X, Y, pose: CornerPose) -> tuple[np.ndarray, np.ndarray]:
    """Corner-frame coordinates (u along local +x, v along local +y), float32."""
    a = math.radians(pose.angle_deg)
    c, s = math.cos(a), math.sin(a)
    u = cv2.addWeighted(X, c, Y, s, -(pose.x_px * c + pose.y_px * s))
    v = cv2.addWeighted(X, -s, Y, c, -(-pose.x_px * s + pose.y_px * c))
    return u, v


def _step_lut(blur_px: float) -> tuple[float, np.ndarray]:
    """(k, lut): Phi(d / s) == lut[round(k d + 128)] with d quantised to 1/k px.

    ``s`` combines the Gaussian PSF with the pixel's box; k is chosen so that the
    LUT spans +-6 s, giving a position quantisation below 0.02 px (zero mean).
    """
    s = math.sqrt(blur_px * blur_px + 1.0 / 12.0)
    k = 128.0 / (6.0 * s)
    d = (np.arange(256, dtype=np.float64) - 128.0) / k
    lut = 1.0 / (1.0 + np.exp(-_LOGISTIC_K * d / s))
    lut[0], lut[255] = 0.0, 1.0
    return k, lut.astype(np.float32).reshape(1, 256)


def _halfplane(X, Y, x0, y0, c, s, blur_px):
    """Blurred coverage Phi(d / s) of the half-plane d = c (x - x0) + s (y - y0) >= 0."""
    k, lut = _step_lut(blur_px)
    idx = cv2.addWeighted(X, c * k, Y, s * k, 128.0 - k * (x0 * c + y0 * s), dtype=cv2.CV_8U)
    return cv2.LUT(idx, lut)


def _quadrant(X, Y, pose: CornerPose, blur_px: float) -> np.ndarray:
    a = math.radians(pose.angle_deg)
    c, s = math.cos(a), math.sin(a)
    cu = _halfplane(X, Y, pose.x_px, pose.y_px, c, s, blur_px)
    cv_ = _halfplane(X, Y, pose.x_px, pose.y_px, -s, c, blur_px)
    return cv2.multiply(cu, cv_)


def _speckle(rng, w, h, grain_px: float, amp: float) -> np.ndarray:
    """Isotropic low-pass noise of about ``grain_px`` grain, ~amp peak-to-peak."""
    g = max(1.0, grain_px)
    sw, sh = max(4, int(w / g) + 2), max(4, int(h / g) + 2)
    small = rng.standard_normal((sh, sw)).astype(np.float32)
    small = cv2.GaussianBlur(small, (0, 0), 0.7)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    std = float(big.std()) or 1.0
    return big * np.float32(amp / (4.0 * std))


def _mtf(period_px: float, blur_px: float) -> float:
    """Contrast left of a sinusoid of the given period after Gaussian blur."""
    return math.exp(-2.0 * (math.pi * blur_px / max(period_px, 1e-3)) ** 2)


def _film_texture(film: FilmLayer, u, v, rng, blur_px: float, shape) -> np.ndarray:
    w = 2.0 * math.pi / max(film.period_px, 1.0)
    amp = film.texture_amp * _mtf(film.period_px, blur_px)
    if film.texture_angle_deg and film.texture in ("prism", "dots"):
        t = math.radians(film.texture_angle_deg)
        u, v = (cv2.addWeighted(u, math.cos(t), v, math.sin(t), 0.0),
                cv2.addWeighted(u, -math.sin(t), v, math.cos(t), 0.0))
    if film.texture == "prism":
        t = np.cos(u * np.float32(w))
        t *= np.float32(amp / 2.0)
    elif film.texture == "dots":
        a = np.cos(u * np.float32(w))
        a += 1.0
        b = np.cos(v * np.float32(w))
        b += 1.0
        a *= b
        a *= a
        t = a * np.float32(amp / 16.0) - np.float32(amp / 4.0)
    elif film.texture in ("speckle", "mottle"):
        h, wd = shape
        t = _speckle(rng, wd, h, film.period_px, film.texture_amp)
    else:
        t = np.zeros(shape, np.float32)
    t += np.float32(film.gray)
    return t


def _lowpass(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Heavy Gaussian blur done at 1/8 resolution (cheap for large sigmas)."""
    h, w = img.shape
    f = 8
    small = cv2.resize(img, (w // f, h // f), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), max(0.5, sigma_px / f), borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _corner_levels(img: np.ndarray, diffused: np.ndarray, pose: CornerPose,
                   arm_px: float = 300.0) -> tuple[float, float]:
    """(mean of ``diffused`` just inside the corner, mean of ``img`` just outside it).

    Inside: 10..160 px from both edges; outside: the bands 8..60 px beyond each edge
    along the first ``arm_px`` of the arms (what the plate is seen against)."""
    a = math.radians(pose.angle_deg)
    c, s = math.cos(a), math.sin(a)
    g = np.linspace(10.0, 160.0, 16)
    uu, vv = np.meshgrid(g, g)
    t = np.linspace(-8.0, arm_px, 60)
    d = np.linspace(-60.0, -8.0, 8)
    tt, dd = np.meshgrid(t, d)
    out_u = np.concatenate([tt.ravel(), dd.ravel()])
    out_v = np.concatenate([dd.ravel(), tt.ravel()])
    levels = []
    for src, (u, v) in ((diffused, (uu.ravel(), vv.ravel())), (img, (out_u, out_v))):
        x = (pose.x_px + c * u - s * v).astype(np.float32)
        y = (pose.y_px + s * u + c * v).astype(np.float32)
        vals = cv2.remap(src, x[:, None], y[:, None], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        levels.append(float(np.mean(vals)))
    return levels[0], levels[1]


def _draw_features(layer: np.ndarray, scene: DpScene, fixture: bool = False) -> None:
    """The back plate's features in the BLM's frame on ``layer`` (or, ``fixture``, the
    fixture's features in image coordinates)."""
    frame = CornerPose(0.0, 0.0, 0.0) if fixture else scene.blm
    base = scene.background_gray if fixture else scene.blm_gray
    a = math.radians(frame.angle_deg)
    c, s = math.cos(a), math.sin(a)
    for f in (scene.fixture_features if fixture else scene.features):
        x = frame.x_px + c * f.u_px - s * f.v_px
        y = frame.y_px + s * f.u_px + c * f.v_px
        shift = 4
        ctr = (int(round(x * 16)), int(round(y * 16)))
        axes = (max(1, int(round(f.w_px * 8))), max(1, int(round(f.h_px * 8))))
        if f.kind == "rib":
            box = cv2.boxPoints(((x, y), (f.w_px, f.h_px), frame.angle_deg))
            pts = np.round(box * 16).astype(np.int32)
            cv2.fillPoly(layer, [pts], float(base + f.gray_delta), cv2.LINE_AA, shift)
        else:
            cv2.ellipse(layer, ctr, axes, frame.angle_deg, 0, 360,
                        float(base + f.gray_delta), -1, cv2.LINE_AA, shift)


def render_dp_scene(scene: DpScene) -> np.ndarray:
    """Render a scene.

    Parameters
    ----------
    scene : DpScene

    Returns
    -------
    ndarray of shape (scene.height, scene.width), uint8
        Deterministic given ``scene`` (including its ``seed``).
    """
    w, h = int(scene.width), int(scene.height)
    rng = np.random.default_rng(scene.seed)
    X, Y, R2 = _grid(w, h)
    grain = _speckle(rng, w, h, 3.0, 1.0)   # one grain field: fixture and brushed metal
    img = grain * np.float32(6.0)
    img += np.float32(scene.background_gray)
    if scene.fixture_features:
        flat = np.full_like(img, np.float32(scene.background_gray))
        _draw_features(flat, scene, fixture=True)
        flat -= np.float32(scene.background_gray)
        img += flat

    # back plate with stamped features
    cov = _quadrant(X, Y, scene.blm, scene.edge_blur_px)
    metal = grain * np.float32(scene.blm_texture_amp)
    metal += np.float32(scene.blm_gray)
    _draw_features(metal, scene)
    metal -= img
    metal *= cov
    img += metal

    for film in scene.films:
        cov = _quadrant(X, Y, film.pose, scene.edge_blur_px)
        u = v = None
        if film.texture in ("prism", "dots"):
            u, v = _local(X, Y, film.pose)
        tex = _film_texture(film, u, v, rng, scene.edge_blur_px, (h, w))
        tex -= img
        cov *= np.float32(film.alpha)
        tex *= cov
        img += tex

    if scene.plate is not None:
        cov = _quadrant(X, Y, scene.plate, scene.plate_edge_blur_px)
        beneath = _lowpass(img, scene.plate_diffusion_px)
        if scene.plate_contrast is None:
            beneath -= np.float32(scene.top_film_gray)
            beneath *= np.float32(scene.plate_transmission)
            beneath += np.float32(scene.plate_gray)
        else:
            # the plate's level: what lies under it, diffused and attenuated, about a base
            # set so that just inside the corner it differs by plate_contrast from just outside
            inside, outside = _corner_levels(img, beneath, scene.plate)
            beneath -= np.float32(inside)
            beneath *= np.float32(scene.plate_transmission)
            beneath += np.float32(outside + scene.plate_contrast)
        if scene.plate_roughness > 0:
            beneath += _speckle(rng, w, h, 2.0, 4.0 * scene.plate_roughness)
        if scene.plate_mottle > 0:
            beneath += _speckle(rng, w, h, scene.plate_mottle_px, scene.plate_mottle)
        if scene.plate_shading:
            u, _ = _local(X, Y, scene.plate)
            beneath += u * np.float32(scene.plate_shading / 1000.0)
        beneath -= img
        beneath *= cov
        img += beneath

    if scene.vignetting:
        img *= 1.0 - np.float32(scene.vignetting) * R2
    if scene.gain != 1.0 or scene.offset:
        img = cv2.addWeighted(img, float(scene.gain), img, 0.0, float(scene.offset))
    if scene.shot_noise > 0:
        noise = np.empty_like(img)
        cv2.setRNGSeed(int(scene.seed) & 0x7FFFFFFF)
        cv2.randn(noise, 0.0, 1.0)
        var = np.maximum(img, 0.0)
        var *= np.float32(scene.shot_noise)
        var += np.float32(scene.noise_sigma ** 2)
        noise *= np.sqrt(var)
        img += noise
    elif scene.noise_sigma > 0:
        noise = np.empty_like(img)
        cv2.setRNGSeed(int(scene.seed) & 0x7FFFFFFF)
        cv2.randn(noise, 0.0, float(scene.noise_sigma))
        img += noise
    out = np.empty((h, w), np.uint8)
    np.clip(img, 0, 255, out=img)
    np.rint(img, out=img)
    out[...] = img
    return out


# -- random scenes ------------------------------------------------------------
_DIFFICULTY = {
    #            contrast   noise      plate blur  vignet     gain        films   transm.     tex amp   distr.(px)
    "easy": dict(contrast=(18, 30), noise=(1.0, 2.0), pblur=(1.0, 1.6), vig=(0.0, 0.15),
                 gain=(0.9, 1.1), films=(2, 3), trans=(0.08, 0.15), tex=(12, 24), near=(40, 200),
                 shading=(0, 3), rough=(0.5, 1.0), spread=10),
    "medium": dict(contrast=(10, 20), noise=(2.0, 3.5), pblur=(1.5, 2.5), vig=(0.1, 0.3),
                   gain=(0.75, 1.25), films=(2, 4), trans=(0.12, 0.25), tex=(14, 30), near=(30, 180),
                   shading=(0, 6), rough=(0.8, 1.5), spread=20),
    "hard": dict(contrast=(6, 12), noise=(3.0, 5.0), pblur=(2.0, 3.5), vig=(0.2, 0.4),
                 gain=(0.6, 1.4), films=(3, 4), trans=(0.18, 0.32), tex=(16, 36), near=(20, 150),
                 shading=(-10, 10), rough=(1.0, 2.0), spread=35),
}
TEXTURES = ("prism", "dots", "speckle", "prism", "speckle")


def _u(rng, lo_hi) -> float:
    return float(rng.uniform(*lo_hi))


def random_dp_scene(rng: np.random.Generator, difficulty: str = "easy", positive: bool = True,
                    plate: CornerPose | None = None, blm: CornerPose | None = None,
                    width: int = WIDTH, height: int = HEIGHT) -> DpScene:
    """Draw a random DP-corner scene.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of every random choice (seeded by the caller).
    difficulty : {'easy', 'medium', 'hard'}
        Contrast, noise, softness, clutter and lighting spreads.
    positive : bool
        With a plate (True) or a negative / target-only scene (False).
    plate, blm : CornerPose, optional
        Force the plate's or the back plate's corner (image coords, x right,
        y down, positive angle turns +x toward +y); drawn at random otherwise.
        ``plate`` given implies a positive scene.

    Returns
    -------
    DpScene
    """
    if difficulty not in _DIFFICULTY:
        raise ValueError(f"difficulty must be one of {sorted(_DIFFICULTY)}, got {difficulty!r}")
    p = _DIFFICULTY[difficulty]
    if blm is None:
        blm = CornerPose(width * 0.30 + rng.uniform(-200, 200), height * 0.30 + rng.uniform(-160, 160),
                         float(rng.uniform(-4, 4)))
    a = math.radians(blm.angle_deg)
    c, s = math.cos(a), math.sin(a)

    def at(du, dv, dang):
        return CornerPose(blm.x_px + c * du - s * dv, blm.y_px + s * du + c * dv,
                          blm.angle_deg + dang)

    # plate: held 40..240 px inside the BLM corner (its misalignment), +-3 deg
    if plate is None and positive:
        plate = at(rng.uniform(40, 240), rng.uniform(40, 240), rng.uniform(-3, 3))
    n_films = int(rng.integers(p["films"][0], p["films"][1] + 1))
    films = []
    base_gray = rng.uniform(120, 200)
    # the films fill the back plate: their corners lie 10..(near) px inside the BLM
    # corner, so they sit around the plate's corner -- some outside the plate (seen
    # sharp: distractors of the same shape), some under it (seen diffused)
    lo, hi = p["near"]
    for k in range(n_films):
        du, dv = rng.uniform(10, 10 + hi), rng.uniform(10, 10 + hi)
        if plate is not None and k == 0:
            # at least one film corner close to the plate's corner, outside it
            ref_u = c * (plate.x_px - blm.x_px) + s * (plate.y_px - blm.y_px)
            ref_v = -s * (plate.x_px - blm.x_px) + c * (plate.y_px - blm.y_px)
            r = _u(rng, (lo * 0.5, lo * 1.5))
            du, dv = (ref_u - r, ref_v + rng.uniform(-r, r)) if rng.random() < 0.5 else \
                (ref_u + rng.uniform(-r, r), ref_v - r)
            du, dv = max(du, 8.0), max(dv, 8.0)
        tex = TEXTURES[int(rng.integers(len(TEXTURES)))]
        gray = float(np.clip(base_gray + rng.uniform(-p["spread"], p["spread"]), 60, 235))
        films.append(FilmLayer(at(du, dv, float(rng.normal(0, 0.7))), tex, gray, _u(rng, p["tex"]),
                               float(rng.uniform(6, 18)) if tex != "speckle" else float(rng.uniform(3, 8)),
                               float(rng.uniform(0.8, 0.97))))
    rng.shuffle(films)
    top = films[-1].gray if films else 150.0
    sign = 1.0 if rng.random() < 0.5 else -1.0
    plate_gray = float(np.clip(top + sign * _u(rng, p["contrast"]), 20, 240))
    features = []
    for _ in range(int(rng.integers(4, 10))):
        along = rng.uniform(20, 900)
        across = rng.uniform(6, 18)
        uu, vv = (along, across) if rng.random() < 0.5 else (across, along)
        kind = "hole" if rng.random() < 0.6 else "rib"
        features.append(StampedFeature(uu, vv, rng.uniform(8, 30), rng.uniform(6, 16),
                                       rng.uniform(-60, -25) if kind == "hole" else rng.uniform(15, 35),
                                       kind))
    return DpScene(
        blm=blm, films=films, plate=plate, width=width, height=height,
        background_gray=float(rng.uniform(25, 60)), blm_gray=float(rng.uniform(95, 140)),
        blm_texture_amp=float(rng.uniform(6, 14)), features=features,
        plate_gray=plate_gray, plate_transmission=_u(rng, p["trans"]),
        plate_diffusion_px=float(rng.uniform(20, 45)), plate_roughness=_u(rng, p["rough"]),
        plate_shading=_u(rng, p["shading"]), plate_edge_blur_px=_u(rng, p["pblur"]),
        edge_blur_px=float(rng.uniform(0.5, 1.0)), vignetting=_u(rng, p["vig"]),
        gain=_u(rng, p["gain"]), offset=float(rng.uniform(-8, 8)), noise_sigma=_u(rng, p["noise"]),
        difficulty=difficulty, seed=int(rng.integers(2 ** 31 - 1)))


def target_only(scene: DpScene) -> DpScene:
    """The same module without the plate (what a camera sees when locating the BLM)."""
    return dataclasses.replace(scene, plate=None)


def teaching_dp_scene(rng: np.random.Generator, difficulty: str = "easy", **kw) -> DpScene:
    """A positive scene fit for teaching the plate template: no film edge runs within
    16 px of the plate's two edges near its corner (an operator picks such a view),
    so the taught edges are the plate's own."""
    for _ in range(200):
        sc = random_dp_scene(rng, difficulty, positive=True, **kw)
        p = sc.plate
        a = math.radians(p.angle_deg)
        c, s = math.cos(a), math.sin(a)
        ok = True
        for f in sc.films:
            du = c * (f.pose.x_px - p.x_px) + s * (f.pose.y_px - p.y_px)
            dv = -s * (f.pose.x_px - p.x_px) + c * (f.pose.y_px - p.y_px)
            if (abs(dv) < 16 and du < 450) or (abs(du) < 16 and dv < 450) or math.hypot(du, dv) < 40:
                ok = False
        if ok:
            return sc
    return sc
