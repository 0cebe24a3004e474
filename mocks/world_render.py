"""The DP cameras' modules: laid from the product's design, rendered with the module's
static layers cached.

A DP camera's view is the module at the station (fixture, back plate, films:
static for the whole cycle) plus, when the robot holds one over it, the plate.
:func:`mocks.dp_scene.render_dp_scene` draws everything on every call (about
0.3-0.7 s per 2592 x 1944 frame on this machine); the simulated camera renders
a frame per grab, so most of a cycle's camera time went into redrawing what
had not changed.  :class:`DpRenderCache` draws the static layers once per
module and composes only the plate per grab, with the same operations in the
same order as ``render_dp_scene`` (the same pixels: checked in
``tests/test_sim_cell_world.py``), then distorts once (a target-only view is
kept distorted; each grab adds only its sensor noise).

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import threading

import numpy as np

from mocks import dp_scene as ds


@dataclasses.dataclass
class _Static:
    img: np.ndarray                 # (H, W) float32, the layers before the plate
    rng: np.random.Generator        # the scene's stream after the static layers' draws
    beneath: dict                   # plate params -> the plate's base (diffused, rough)
    target_only: dict               # camera model id -> distorted uint8 target-only view


def _static_layers(scene: ds.DpScene) -> _Static:
    """Fixture, back plate with its features and the films, as ``render_dp_scene``."""
    w, h = int(scene.width), int(scene.height)
    rng = np.random.default_rng(scene.seed)
    X, Y, _ = ds._grid(w, h)
    grain = ds._speckle(rng, w, h, 3.0, 1.0)
    img = grain * np.float32(6.0)
    img += np.float32(scene.background_gray)
    cov = ds._quadrant(X, Y, scene.blm, scene.edge_blur_px)
    metal = grain * np.float32(scene.blm_texture_amp)
    metal += np.float32(scene.blm_gray)
    ds._draw_features(metal, scene)
    metal -= img
    metal *= cov
    img += metal
    for film in scene.films:
        cov = ds._quadrant(X, Y, film.pose, scene.edge_blur_px)
        u = v = None
        if film.texture in ("prism", "dots"):
            u, v = ds._local(X, Y, film.pose)
        tex = ds._film_texture(film, u, v, rng, scene.edge_blur_px, (h, w))
        tex -= img
        cov *= np.float32(film.alpha)
        tex *= cov
        img += tex
    return _Static(img, rng, {}, {})


def _finish(img: np.ndarray, scene: ds.DpScene) -> np.ndarray:
    """Vignetting, gain / offset and quantisation to uint8 (``img`` is modified)."""
    w, h = int(scene.width), int(scene.height)
    _, _, R2 = ds._grid(w, h)
    if scene.vignetting:
        img *= 1.0 - np.float32(scene.vignetting) * R2
    if scene.gain != 1.0 or scene.offset:
        img = ds.cv2.addWeighted(img, float(scene.gain), img, 0.0, float(scene.offset))
    out = np.empty((h, w), np.uint8)
    np.clip(img, 0, 255, out=img)
    np.rint(img, out=img)
    out[...] = img
    return out


class DpRenderCache:
    """The static layers of one module per camera; see the module docstring.

    ``render(cam, key, scene, camera_model)``: ``key`` names the module (a new key
    redraws the static layers); ``scene`` is the module's DpScene with this grab's
    plate (or None) and ``noise_sigma`` 0 (the caller adds the sensor noise);
    returns the distorted (H, W) uint8 image.
    """

    def __init__(self):
        self._static: dict = {}
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()

    def clear(self) -> None:
        self._static.clear()

    def _get(self, cam: str, key, scene: ds.DpScene) -> _Static:
        hit = self._static.get(cam)
        if hit is None or hit[0] != key:
            hit = (key, _static_layers(dataclasses.replace(scene, plate=None)))
            self._static[cam] = hit
        return hit[1]

    def render(self, cam: str, key, scene: ds.DpScene, camera_model,
               module_shift_px=None) -> np.ndarray:
        """``module_shift_px`` (dx, dy): the whole module (fixture, back plate, films)
        drawn displaced by that sub-pixel amount (bilinear), a per-grab jitter of the
        target; the plate's pose is the scene's own."""
        with self._guard:
            lock = self._locks.setdefault(cam, threading.Lock())
        with lock:                    # one camera at a time; cameras in parallel
            return self._render(cam, key, scene, camera_model, module_shift_px)

    def _render(self, cam: str, key, scene: ds.DpScene, camera_model,
                module_shift_px=None) -> np.ndarray:
        if scene.noise_sigma > 0:
            raise ValueError("the cached renderer draws noise-free frames (noise_sigma 0)")
        st = self._get(cam, key, scene)
        static = st.img
        if module_shift_px is not None and any(module_shift_px):
            dx, dy = (float(v) for v in module_shift_px)
            static = ds.cv2.warpAffine(st.img, np.float32([[1, 0, dx], [0, 1, dy]]),
                                       (st.img.shape[1], st.img.shape[0]),
                                       flags=ds.cv2.INTER_LINEAR,
                                       borderMode=ds.cv2.BORDER_REFLECT)
        if scene.plate is None:
            if static is not st.img:
                return camera_model.apply_distortion(_finish(static, scene))
            hit = st.target_only.get(id(camera_model))
            if hit is None or hit[0] is not camera_model:
                img = _finish(st.img.copy(), scene)
                hit = (camera_model, camera_model.apply_distortion(img))
                st.target_only[id(camera_model)] = hit
            return hit[1]
        w, h = int(scene.width), int(scene.height)
        X, Y, _ = ds._grid(w, h)
        pkey = (scene.plate_diffusion_px, scene.top_film_gray, scene.plate_transmission,
                scene.plate_gray, scene.plate_roughness)
        base = st.beneath.get(pkey)
        if base is None:
            base = ds._lowpass(st.img, scene.plate_diffusion_px)
            base -= np.float32(scene.top_film_gray)
            base *= np.float32(scene.plate_transmission)
            base += np.float32(scene.plate_gray)
            if scene.plate_roughness > 0:
                base += ds._speckle(copy.deepcopy(st.rng), w, h, 2.0, 4.0 * scene.plate_roughness)
            st.beneath.clear()
            st.beneath[pkey] = base
        cov = ds._quadrant(X, Y, scene.plate, scene.plate_edge_blur_px)
        beneath = base.copy()
        if scene.plate_shading:
            u, _ = ds._local(X, Y, scene.plate)
            beneath += u * np.float32(scene.plate_shading / 1000.0)
        beneath -= static
        beneath *= cov
        beneath += static
        return camera_model.apply_distortion(_finish(beneath, scene))


def moved_design(design, blm, rng, tolerance_px: float):
    """The BLM ``design`` (a DpScene) moved rigidly so its back-plate corner sits at
    ``blm``; each film keeps its place in the module up to a lamination tolerance of
    ``tolerance_px`` (uniform, per axis).  Image angles: x right, y down, positive
    turns +x toward +y."""
    a0, a1 = math.radians(design.blm.angle_deg), math.radians(blm.angle_deg)
    c0, s0, c1, s1 = math.cos(a0), math.sin(a0), math.cos(a1), math.sin(a1)
    films = []
    for f in design.films:
        dx, dy = f.pose.x_px - design.blm.x_px, f.pose.y_px - design.blm.y_px
        u, v = c0 * dx + s0 * dy, -s0 * dx + c0 * dy       # in the module's frame
        u += rng.uniform(-tolerance_px, tolerance_px)
        v += rng.uniform(-tolerance_px, tolerance_px)
        pose = ds.CornerPose(blm.x_px + c1 * u - s1 * v, blm.y_px + s1 * u + c1 * v,
                             blm.angle_deg + (f.pose.angle_deg - design.blm.angle_deg))
        films.append(dataclasses.replace(f, pose=pose))
    return dataclasses.replace(design, blm=blm, films=films, seed=int(rng.integers(2**31 - 1)))
