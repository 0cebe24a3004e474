"""``file://GLOB`` camera: replays image files in sorted order.

``file://shots/*.png`` (relative to the working directory) or
``file:///abs/path/*.bmp``.  Options: ``loop=1`` (default; start again after
the last file) or ``loop=0`` (after the last file every grab raises
:class:`~cellctl.errors.CameraTimeout`), ``gray=1`` (deliver (H, W) uint8).
A file that cannot be decoded raises :class:`~cellctl.errors.FrameError`
naming the file; the next grab moves on to the next file.
"""

from __future__ import annotations

import glob
import logging
import os
import threading
import time

import cv2
import numpy as np

from controller.devices.base import Frame
from controller.devices.registry import DeviceUrl, register
from cellctl.errors import CameraError, CameraTimeout, ConfigError, FrameError

log = logging.getLogger(__name__)


def to_uint8_image(img: np.ndarray, *, gray: bool) -> np.ndarray:
    """Normalise a decoded image to (H, W) uint8 gray or (H, W, 3) uint8 BGR.

    16-bit data is scaled by 1/257; alpha is dropped; colour -> gray by
    cv2.COLOR_BGR2GRAY (0.299 R + 0.587 G + 0.114 B).
    """
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise FrameError(f"unsupported pixel type {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if gray and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(img)


class FileCamera:
    """Replay of image files matching ``pattern`` (sorted by name)."""

    def __init__(self, pattern: str, *, name: str = "camera", loop: bool = True,
                 gray: bool = False, url: str | None = None):
        self.pattern, self.name, self.loop, self.gray = pattern, name, bool(loop), bool(gray)
        self.url = url or f"file://{pattern}"
        self.files: list[str] = []
        self._next = 0
        self._lock = threading.Lock()

    def open(self) -> None:
        self.files = sorted(f for f in glob.glob(os.path.expanduser(self.pattern))
                            if os.path.isfile(f))
        if not self.files:
            raise CameraError(f"no image files match {self.pattern!r} "
                              f"(from {os.getcwd()})", device=self.url)
        self._next = 0

    def close(self) -> None:
        self.files = []

    def grab(self, timeout_s: float = 2.0) -> Frame:
        with self._lock:
            if not self.files:
                raise CameraError("camera not open", device=self.url, request="grab")
            if self._next >= len(self.files):
                if not self.loop:
                    raise CameraTimeout(f"all {len(self.files)} files replayed (loop=0)",
                                        device=self.url, request="grab")
                self._next = 0
            index = self._next
            path = self.files[index]
            self._next += 1
        t0 = time.time()
        img = _read(path, self.url)
        if time.time() - t0 > timeout_s:
            raise CameraTimeout(f"reading {path} took longer than {timeout_s} s",
                                device=self.url, request="grab")
        return Frame(to_uint8_image(img, gray=self.gray), t0, self.name,
                     {"path": path, "index": index})


    def preview(self, timeout_s: float = 1.0) -> None:
        """No live image: a replay shows only what the cycles grabbed (the next file is
        the next cycle's, never the screen's)."""
        return None


def _read(path: str, url: str) -> np.ndarray:
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise FrameError(f"cannot read {path}: {exc}", device=url, request="grab") from None
    if data.size == 0:
        raise FrameError(f"empty image file {path}", device=url, request="grab")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise FrameError(f"corrupt or unsupported image file {path}", device=url,
                         request="grab")
    return img


def _flag(url: DeviceUrl, key: str, default: bool) -> bool:
    v = url.query.get(key)
    if v is None:
        return default
    if v.lower() in ("1", "true", "yes", "on"):
        return True
    if v.lower() in ("0", "false", "no", "off"):
        return False
    raise ConfigError(f"{key}={v!r} must be 0 or 1 in {url.raw!r}", key="cameras")


def _factory(url: DeviceUrl, name: str, **_options):
    if not url.path:
        raise ConfigError(f"file camera URL needs a glob: {url.raw!r}", key="cameras")
    unknown = set(url.query) - {"loop", "gray"}
    if unknown:
        raise ConfigError(f"unknown file camera option {sorted(unknown)[0]!r} in {url.raw!r} "
                          "(known: loop, gray)", key="cameras")
    return FileCamera(url.path, name=name, loop=_flag(url, "loop", True),
                      gray=_flag(url, "gray", False), url=url.raw)


register("camera", "file", _factory)
