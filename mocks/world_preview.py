"""The simulated cameras' live view: small display images that are not inspection grabs.

An operator screen shows each camera at 5 Hz or more (docs/HMI.md).  A real camera
delivers those frames itself; the simulated one would have to render 5 MP frames on
the line PC's CPU (75 ms a DP frame with the plate in view, 200 ms a drip frame,
measured on the 2-core machine), which the cycles' own vision would then compete
with.  So a preview (the world server's ``preview`` command) is drawn only when what
the camera sees changed (the scene key: the module and the visible plate's pose for
a DP camera; the batch, the light and a held part for the drip camera), at most every
``min_render_s``, in a background thread (until it is done the previous drawing is
shown: the live image lags the scene by one drawing, up to 1-2 s on the shared 2-core
machine), downscaled once, and given fresh sensor noise each time it is asked for: a
live image, as a camera's of a scene that does not move differs only by its noise.  A preview never takes an armed fault, never counts as a grab and never draws
from the world's random stream (so a seeded run sees the same parts with or without
a screen).
"""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np

PREVIEW_WIDTH = 640
#: at most one new drawing a second per camera: while the robot moves the scene changes
#: all the time, and three cameras drawn every 0.4 s took about a core of the 2-core
#: line PC from the cycle's own vision and the emulators (a first run at load 18 saw a
#: PLC-heartbeat fault); the screen still changes at its rate (fresh noise per frame)
MIN_RENDER_S = 1.0
NOISE_LEVELS = 2          # +-2 grey levels of uniform noise on the small image


def scene_key(world, cam: str):
    """What camera ``cam`` of ``world`` sees now, as a comparable value (its preview is
    drawn anew only when this changes)."""
    tcp, held = world.tcp, world.held
    if cam == "drip":
        d = world.drip
        low = tcp is not None and tcp.z_mm < d.s.conveyor_z_mm + 60.0
        hp = d.held_px(tcp, held) if low else None
        hkey = None if hp is None else tuple(round(float(v), 1) for v in hp.values())
        return ("drip", id(d.scene), len(d.scene.parts), int(d.light_level), hkey)
    dp = world.dp
    vp = dp.visible_plate(tcp, held)
    pkey = None if vp is None else (round(vp[0].x_mm, 2), round(vp[0].y_mm, 2),
                                    round(vp[0].theta_rad, 5))
    return ("dp", world.product, world.cycle, pkey)


class PreviewCache:
    """Per camera: the last drawn preview and the key it was drawn for (thread-safe)."""

    def __init__(self, width: int = PREVIEW_WIDTH, min_render_s: float = MIN_RENDER_S,
                 noise_levels: int = NOISE_LEVELS, seed: int = 0):
        self.width, self.min_render_s = int(width), float(min_render_s)
        self.noise_levels = int(noise_levels)
        self._seed = int(seed)                        # never the world's stream
        self._rngs: dict[str, np.random.Generator] = {}
        self._cache: dict[str, tuple] = {}            # cam -> (key, t_drawn, image)
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        self._drawing: set[str] = set()               # cameras being drawn in the background
        self.renders = 0

    def _job(self, world, cam: str):
        """The noise-free full frame as a callable (the scene is fixed now)."""
        if cam == "drip":
            return world.drip.render_job(0, world.tcp, world.held)
        return world.dp.render_job(cam, 0, world.tcp, world.held)

    def _draw(self, cam: str, key, job, width: int) -> tuple:
        try:
            full = job()
            h, w = full.shape[:2]
            scale = min(1.0, width / float(w))
            small = cv2.resize(full, (max(1, round(w * scale)), max(1, round(h * scale))),
                               interpolation=cv2.INTER_AREA)
            hit = (key, time.monotonic(), small, small.shape[1] / w)
            self._cache[cam] = hit
            self.renders += 1
            return hit
        finally:
            self._drawing.discard(cam)

    def preview(self, world, lock, cam: str, width: int | None = None
                ) -> tuple[np.ndarray, float, float]:
        """``(image, timestamp_s, scale)``: camera ``cam``'s display image, at most
        ``width`` px wide (``scale``: its px per full-frame px); ``lock`` is the world's
        (held only while the scene is read)."""
        if cam not in world.cameras:
            raise ValueError(f"no camera {cam!r} (have {', '.join(world.cameras)})")
        width = max(64, min(int(width or self.width), 2592))
        with self._guard:
            cam_lock = self._locks.setdefault(cam, threading.Lock())
        with cam_lock:
            with lock:
                key = (scene_key(world, cam), width)
                hit = self._cache.get(cam)
                stale = hit is None or (hit[0] != key and
                                        time.monotonic() - hit[1] >= self.min_render_s)
                job = self._job(world, cam) if stale and cam not in self._drawing else None
                ts = time.time()
            if job is not None and hit is None:        # the first: drawn now
                hit = self._draw(cam, key, job, width)
            elif job is not None:                      # later: drawn beside, shown when done
                self._drawing.add(cam)
                threading.Thread(target=self._draw, args=(cam, key, job, width), daemon=True,
                                 name=f"world-preview-{cam}").start()
            img, scale = hit[2], hit[3]
            rng = self._rngs.setdefault(cam, np.random.default_rng(
                [self._seed, len(self._rngs)]))
            noise = rng.integers(-self.noise_levels, self.noise_levels + 1, img.shape,
                                 dtype=np.int16)
        noise += img
        return np.clip(noise, 0, 255).astype(np.uint8), ts, scale
