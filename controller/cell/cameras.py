"""Camera grabs with retries, in parallel for the two DP cameras.

A grab that fails with :class:`~cellctl.errors.FrameError` (corrupt frame)
or :class:`~cellctl.errors.CameraTimeout` is retried ``cameras.NAME.retries``
times; then the cycle faults with :class:`~cellctl.errors.CameraError`
(fault 4) naming the camera and the last error.

One thread uses a camera at a time (a driver is not thread-safe): every grab
holds that camera's lock.  :meth:`CameraSet.preview` (an operator screen's
live view) never waits for it: a camera a cycle is using, or about to use
(:meth:`CameraSet.grab_and` marks its cameras busy for their grabs), is
skipped, so a cycle waits at most for one preview already under way; while the
cycle's vision works on the frames it grabbed, the cameras are free again.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

from controller.devices.base import Frame
from cellctl.errors import CameraError, CameraTimeout, ConfigError, FrameError

log = logging.getLogger(__name__)


class CameraSet:
    """The cell's cameras by config name, with retrying and parallel grabs."""

    def __init__(self, cameras: dict, cfg_cameras: dict):
        self.cameras = dict(cameras)
        self.cfg = cfg_cameras
        self._pool = ThreadPoolExecutor(max_workers=max(1, min(4, len(cameras))),
                                        thread_name_prefix="cell-cam")
        self.retries_used = 0
        self._locks = {n: threading.Lock() for n in self.cameras}
        self._busy: dict[str, int] = {n: 0 for n in self.cameras}
        self._busy_guard = threading.Lock()

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def require(self, names) -> None:
        missing = [n for n in names if n not in self.cameras]
        if missing:
            raise ConfigError(f"camera(s) {', '.join(missing)} not configured in [cameras] "
                              f"(known: {', '.join(sorted(self.cameras))})")

    def grab(self, name: str, token=None) -> Frame:
        """One frame from ``name``, retried on FrameError / CameraTimeout."""
        cam = self.cameras[name]
        c = self.cfg.get(name, {})
        retries, timeout = int(c.get("retries", 2)), float(c.get("timeout_s", 2.0))
        last = None
        for attempt in range(retries + 1):
            if token is not None:
                token.check()
            try:
                with self._locks[name]:
                    frame = cam.grab(timeout_s=timeout)
                if attempt:
                    log.info("camera %s: frame after %d retr%s", name, attempt,
                             "y" if attempt == 1 else "ies")
                return frame
            except (FrameError, CameraTimeout) as exc:
                last = exc
                self.retries_used += 1
                log.warning("camera %s: %s (attempt %d of %d)", name, exc, attempt + 1,
                            retries + 1)
        raise CameraError(f"no good frame after {retries + 1} attempts: {last}", device=name)

    def grab_and(self, names, func: Callable[[str, Frame], object], token=None) -> dict:
        """Grab every camera, then run ``func(name, frame)`` on each; both phases in parallel.

        All frames are acquired first (as a triggered pair: the images show the same
        robot pose) and only then processed, so the processing of one camera never
        competes with the acquisition of the other, and its time is the vision time
        alone.  Returns ``{name: (frame, func result)}``; the first exception is raised
        (after every task has finished).
        """
        names = list(names)
        with self.busy(names):           # the cameras are the cycle's while they grab
            frames = self._each(names, lambda n: self.grab(n, token))
        if token is not None:
            token.check()
        results = self._each(names, lambda n: func(n, frames[n]))
        return {n: (frames[n], results[n]) for n in names}

    # -- the live view's side ----------------------------------------------------------------
    class _Busy:
        def __init__(self, outer, names):
            self.o, self.names = outer, [n for n in names if n in outer._busy]

        def __enter__(self):
            with self.o._busy_guard:
                for n in self.names:
                    self.o._busy[n] += 1

        def __exit__(self, *exc):
            with self.o._busy_guard:
                for n in self.names:
                    self.o._busy[n] -= 1
            return False

    def busy(self, names):
        """Context: ``names`` are the cycle's now (:meth:`preview` leaves them alone)."""
        return CameraSet._Busy(self, names)

    def preview(self, name: str, timeout_s: float = 1.0) -> Frame | None:
        """A frame for display only, or None when ``name`` is in use or has no live image.

        A camera with the preview capability (:class:`~controller.devices.base.PreviewCamera`)
        gives its display image, beside the grabs (it is no inspection grab); any other is
        grabbed when the cycle does not use it.  Never waits for a cycle's grab; errors
        propagate (the caller shows them).
        """
        if name not in self.cameras:
            return None
        take = getattr(self.cameras[name], "preview", None)
        if callable(take):               # served beside the grabs (PreviewCamera)
            return take(timeout_s)
        if self._busy.get(name):
            return None
        lock = self._locks[name]
        if not lock.acquire(blocking=False):
            return None
        try:
            return self.cameras[name].grab(timeout_s=timeout_s)
        finally:
            lock.release()

    def _each(self, names, work) -> dict:
        if len(names) == 1:
            return {names[0]: work(names[0])}
        futs = {n: self._pool.submit(work, n) for n in names}
        out, first_exc = {}, None
        for n, fut in futs.items():
            try:
                out[n] = fut.result()
            except BaseException as exc:  # re-raised below after all finished
                first_exc = first_exc or exc
        if first_exc is not None:
            raise first_exc
        return out


def timed(func, *a, **kw):
    t0 = time.perf_counter()
    r = func(*a, **kw)
    return r, (time.perf_counter() - t0) * 1000.0
