"""A randomized family of DP-corner scenes (domain randomization) for the corner matcher.

:func:`mocks.dp_scene.random_dp_scene` draws the three fixed difficulties of the first
benchmark: one module design style, the plate's level tied to the top film.  This family
draws every scene independently from wide ranges, so that a template taught on one
scene meets, in every other, a background it has never seen (issue 11):

* the back plate, its stamped features (holes, ribs, large flat pads and labels) and
  the films under and around the plate corner are new in every scene;
* the plate's contrast to what lies just outside its corner is of either sign and
  10 to 45 gray levels; its level follows what lies under it at very low spatial
  frequency only (diffused over 25-60 px sigma, 10-45 % transmitted: a thick diffuser
  held above the module), and it has a faint cloudiness of its own;
* films with prism lines (any direction), dot grids, fine speckle or faint low-frequency
  mottle, from about the sensor noise (3 gray peak to peak) to strong (30), 3 to 97 %
  opaque (what lies under a thin film shows through it sharply);
* film corners within 3 deg of the plate's angle, some of them 5 to 40 px outside the
  plate's corner (distractors of the same shape), some under the plate;
* negatives: the same without the plate;
* vignetting 0-0.4, gain 0.8-1.2, offset +-8, sensor noise sigma 1-3 (partly
  signal-dependent), plate edge blur 1-3 px, film edge blur 0.5-2 px.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.  The plate's
interior is the quadrant between its local +x and +y directions (as in
:class:`mocks.dp_scene.CornerPose`).
"""

from __future__ import annotations

import math

import numpy as np

from mocks.dp_scene import HEIGHT, WIDTH, CornerPose, DpScene, FilmLayer, StampedFeature

FAMILY = "random"
# every optical film has a texture of its own (prism sheets, light-guide dots, diffuser
# films' grain, the cloudiness of a cheap diffuser film): a film without any would be a
# plate for any camera
_KINDS = ("prism", "dots", "speckle", "mottle")
_KIND_P = (0.3, 0.2, 0.25, 0.25)


def _loguniform(rng, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _film(rng, pose: CornerPose) -> FilmLayer:
    kind = str(rng.choice(_KINDS, p=_KIND_P))
    period = {"prism": rng.uniform(4, 30), "dots": rng.uniform(5, 20), "speckle": rng.uniform(2, 6),
              "mottle": rng.uniform(8, 30), "plain": 8.0}[kind]
    # peak-to-peak, from faint (about the sensor noise) to strong; mottle is always faint;
    # a fine speckle needs a little more to show above the noise at all
    lo = {"speckle": 4.0}.get(kind, 3.0)
    amp = _loguniform(rng, lo, 10.0) if kind == "mottle" else _loguniform(rng, lo, 30.0)
    angle = float(rng.uniform(-45, 45)) if kind == "prism" else float(rng.uniform(-5, 5))
    return FilmLayer(pose, kind, float(rng.uniform(60, 220)), amp, float(period),
                     float(rng.uniform(0.03, 0.97)) if rng.random() < 0.3 else float(rng.uniform(0.6, 0.97)),
                     angle)


def _features(rng, n: int, reach_px: float) -> list[StampedFeature]:
    """Stamped holes, ribs and large flat pads / labels of the back plate, in its frame."""
    out = []
    for _ in range(n):
        u, v = rng.uniform(0, reach_px, 2)
        r = rng.random()
        if r < 0.4:
            out.append(StampedFeature(u, v, rng.uniform(6, 40), rng.uniform(6, 40),
                                      rng.uniform(-60, -15), "hole"))
        elif r < 0.75:
            out.append(StampedFeature(u, v, rng.uniform(10, 120), rng.uniform(6, 30),
                                      rng.choice([-1, 1]) * rng.uniform(10, 40), "rib"))
        else:  # a pad, label or cut-out: flat, straight-edged, up to a plate corner's size
            out.append(StampedFeature(u, v, rng.uniform(60, 450), rng.uniform(60, 450),
                                      rng.choice([-1, 1]) * rng.uniform(8, 45), "rib"))
    return out


def family_scene(rng: np.random.Generator, positive: bool = True, plate: CornerPose | None = None,
                 width: int = WIDTH, height: int = HEIGHT) -> DpScene:
    """Draw one scene of the randomized family.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of every random choice (seeded by the caller).
    positive : bool
        With the plate (True) or only the module (False).
    plate : CornerPose, optional
        The plate's corner (x right, y down, positive angle turns +x toward +y);
        default: anywhere in the middle of the view, turned +-8 deg.  It also places the
        module in a negative scene.
    width, height : int
        Image size, pixels.

    Returns
    -------
    DpScene
        ``difficulty`` is ``'random'``.
    """
    if plate is None:
        plate = CornerPose(float(rng.uniform(0.28, 0.58) * width), float(rng.uniform(0.25, 0.65) * height),
                           float(rng.uniform(-8, 8)))
    a = math.radians(plate.angle_deg)
    c, s = math.cos(a), math.sin(a)

    def at(du, dv, dang):
        return CornerPose(plate.x_px + c * du - s * dv, plate.y_px + s * du + c * dv,
                          plate.angle_deg + dang)

    blm = at(-rng.uniform(60, 700), -rng.uniform(60, 600), float(rng.uniform(-3, 3)))
    films = []
    n_films = int(rng.integers(1, 5))
    near = rng.random() < 0.6
    for k in range(n_films):
        if near and k == 0:
            # a film corner 5..40 px outside the plate's, beside one arm or both
            r = rng.uniform(5, 40)
            du, dv = ((-r, rng.uniform(-r, r)) if rng.random() < 0.5 else (rng.uniform(-r, r), -r))
        else:
            du, dv = rng.uniform(-250, 250, 2)
        films.append(_film(rng, at(du, dv, float(rng.uniform(-3, 3)))))
    rng.shuffle(films)
    reach = float(max(width, height))
    shot = rng.random() < 0.5
    sigma = float(rng.uniform(1.0, 3.0))
    read = sigma * math.sqrt(rng.uniform(0.2, 1.0)) if shot else sigma
    fixture = [StampedFeature(float(rng.uniform(0, width)), float(rng.uniform(0, height)), f.w_px, f.h_px,
                              f.gray_delta, f.kind) for f in _features(rng, int(rng.integers(0, 10)), 1.0)]
    return DpScene(
        blm=blm, films=films, fixture_features=fixture, plate=plate if positive else None, width=width, height=height,
        background_gray=float(rng.uniform(15, 70)), blm_gray=float(rng.uniform(60, 150)),
        blm_texture_amp=float(rng.uniform(4, 12)), features=_features(rng, int(rng.integers(3, 15)), reach),
        plate_gray=150.0, plate_contrast=float(rng.choice([-1, 1]) * rng.uniform(10, 45)),
        plate_transmission=float(rng.uniform(0.10, 0.45)), plate_diffusion_px=float(rng.uniform(25, 60)),
        plate_roughness=float(rng.uniform(0.2, 0.4)), plate_mottle=float(rng.uniform(0.3, 0.6)),
        plate_mottle_px=float(rng.uniform(5, 12)), plate_shading=float(rng.uniform(-10, 10)),
        plate_edge_blur_px=float(rng.uniform(1.0, 3.0)), edge_blur_px=float(rng.uniform(0.5, 2.0)),
        vignetting=float(rng.uniform(0.0, 0.4)), gain=float(rng.uniform(0.8, 1.2)),
        offset=float(rng.uniform(-8, 8)), noise_sigma=read,
        # shot noise: variance shot * gray, the rest of sigma^2 at mid-gray (128)
        shot_noise=(sigma * sigma - read * read) / 128.0 if shot else 0.0,
        difficulty=FAMILY, seed=int(rng.integers(2 ** 31 - 1)))


def family_teach_scene(rng: np.random.Generator, width: int = WIDTH, height: int = HEIGHT) -> DpScene:
    """A teaching scene of the family: the plate's corner near the middle of the view at
    the canonical angle 0 (as an operator teaches it), everything else random -- except
    that no film corner lies within 12 px of the plate's (there the two corners' edges
    cannot be told apart; an operator looking at the teach picture takes another view)."""
    for _ in range(100):
        plate = CornerPose(float(rng.uniform(0.4, 0.55) * width), float(rng.uniform(0.4, 0.55) * height), 0.0)
        sc = family_scene(rng, True, plate, width, height)
        if all(max(abs(f.pose.x_px - plate.x_px), abs(f.pose.y_px - plate.y_px)) >= 12.0 for f in sc.films):
            return sc
    return sc


def issue_rois(corner_xy, shape_half_px: float = 200.0, surface_px=(20.0, 180.0)):
    """The ROIs of the issue's teach contract for a corner at angle 0 (interior toward +x, +y):
    a square of side 2 * ``shape_half_px`` centred on the corner, and the square from
    ``surface_px[0]`` to ``surface_px[1]`` inside the plate along both edges.

    Returns
    -------
    shape_roi, surface_roi : tuple of 4 float
        ``(x0, y0, x1, y1)``, pixels.
    """
    x, y = float(corner_xy[0]), float(corner_xy[1])
    h = float(shape_half_px)
    lo, hi = (float(v) for v in surface_px)
    return (x - h, y - h, x + h, y + h), (x + lo, y + lo, x + hi, y + hi)
