"""The Camera Protocol for the simulated cell's cameras: ``sim://dp1``, ``sim://dp2``, ``sim://drip``.

URLs
----
``sim://NAME[?fault=KIND@N,...]``
    Camera ``NAME`` (``dp1``, ``dp2``, ``drip``) of the world server of the
    simulated cell running in this process (:func:`mocks.sim_cell.current`).
``world://HOST:PORT/NAME[?fault=...]``
    The same camera of the world server at ``HOST:PORT``, for a process that does
    not run the simulated cell itself (``SimCell.resolved_config()`` writes these):
    the world server's frame protocol (:mod:`mocks.world_server`) is then this
    camera's wire protocol, as GigE Vision is a real camera's.

``fault`` injects faults from the config, as ros2_control mocks do: ``timeout@3``
(the 3rd grab gets no answer), ``corrupt@5`` (the 5th grab returns an incomplete
frame); several comma-separated.  Faults can also be armed at run time through
the world (``SimCell.inject_camera_fault``).

A grab returns exactly what the world renders from the robot's true pose;
the frame carries no truth (``meta`` holds only the grab counter).
"""

from __future__ import annotations

import logging
import socket
import threading
import time

import numpy as np

from controller.devices.base import Frame
from controller.devices.registry import DeviceUrl, register
from cellctl.errors import CameraError, CameraTimeout, ConfigError, FrameError
from mocks.world_server import WorldClient

log = logging.getLogger(__name__)

CAMERAS = ("dp1", "dp2", "drip")


def _parse_faults(text: str, url: str) -> dict[int, str]:
    out: dict[int, str] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        kind, _, n = item.partition("@")
        if kind not in ("timeout", "corrupt") or not n.isdigit() or int(n) < 1:
            raise ConfigError(f"camera fault must be timeout@N or corrupt@N (N >= 1), got "
                              f"{item!r} in {url!r}")
        out[int(n)] = kind
    return out


class SimCamera:
    """A simulated camera of the world server.

    Parameters
    ----------
    world : str
        ``HOST:PORT`` of the world server.
    camera : str
        ``dp1`` | ``dp2`` | ``drip``.
    name : str
        The camera's name in the config (goes into each Frame).
    faults : dict {grab number: "timeout" | "corrupt"}, optional
    """

    def __init__(self, world: str, camera: str, name: str, faults: dict | None = None,
                 url: str = ""):
        self.world, self.camera, self.name = world, camera, name
        self.url = url or f"world://{world}/{camera}"
        self.faults = dict(faults or {})
        self.grabs = 0
        self._client: WorldClient | None = None
        self._ticket: int | None = None
        self._fault: str | None = None
        self._preview_client: WorldClient | None = None
        self._preview_lock = threading.Lock()

    def open(self) -> None:
        if self._client is not None:
            return
        self._client = WorldClient(self.world, timeout_s=5.0)
        try:
            self._client.request("ping", timeout_s=5.0)
        except (OSError, RuntimeError, ValueError) as exc:
            self._client = None
            raise CameraError(f"simulated camera cannot reach the world server at "
                              f"{self.world}: {exc}", device=self.url) from None

    def close(self) -> None:
        with self._preview_lock:
            if self._preview_client is not None:
                self._preview_client.close()
                self._preview_client = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def grab(self, timeout_s: float = 2.0) -> Frame:
        """One frame: (H, W) uint8 for the DP cameras, (H, W, 3) uint8 BGR for ``drip``.

        Raises
        ------
        CameraTimeout : no frame within ``timeout_s``.
        FrameError : an incomplete or malformed frame.
        CameraError : the camera is not open or the world refused.
        """
        fault, t0 = self._count("grab", timeout_s), time.monotonic()
        reply, data = self._request("grab", timeout_s, camera=self.camera)
        return self._frame(reply, data, fault, t0)

    def preview(self, timeout_s: float = 1.0, width: int = 640) -> Frame:
        """A display image at most ``width`` px wide for a live view (the PreviewCamera
        capability): drawn by the world only when the scene changed
        (:mod:`mocks.world_preview`); never an inspection grab (no fault, no count).  It
        has its own connection, so it may run while a grab does (another thread)."""
        if self._client is None:
            raise CameraError("camera is not open", device=self.url, request="preview")
        with self._preview_lock:
            if self._preview_client is None:      # its own connection: beside the grabs
                self._preview_client = WorldClient(self.world, timeout_s=5.0)
            try:
                reply, data = self._preview_client.request("preview", timeout_s=timeout_s,
                                                           camera=self.camera, width=int(width))
            except (socket.timeout, TimeoutError):
                raise CameraTimeout(f"no preview within {timeout_s:.2f} s", device=self.url,
                                    request="preview") from None
            except (OSError, ValueError, RuntimeError) as exc:
                self._preview_client.close()
                self._preview_client = None
                raise CameraError(f"preview link to the simulated camera: {exc}",
                                  device=self.url, request="preview") from None
        shape = tuple(int(v) for v in reply.get("shape", ()))
        if reply.get("status") != "complete" or int(np.prod(shape)) != len(data):
            raise FrameError(f"malformed preview: shape {shape}, {len(data)} bytes",
                             device=self.url, request="preview")
        img = np.frombuffer(data, np.uint8).reshape(shape).copy()
        return Frame(image=img, timestamp_s=float(reply["timestamp_s"]), camera=self.name,
                     meta={"preview": True, "url": self.url,
                           "scale": float(reply.get("scale", 1.0))})

    def trigger(self, timeout_s: float = 2.0) -> None:
        """Expose now; returns when the exposure has ended (the scene may then change).

        The frame is drawn by the world meanwhile and collected by :meth:`fetch` (the
        TriggeredCamera capability, :class:`controller.devices.base.TriggeredCamera`).
        """
        self._fault = self._count("trigger", timeout_s)
        reply, _ = self._request("trigger", timeout_s, camera=self.camera)
        self._ticket = int(reply["ticket"])

    def fetch(self, timeout_s: float = 2.0) -> Frame:
        """The frame of the last :meth:`trigger` (errors as :meth:`grab`)."""
        ticket, self._ticket = self._ticket, None
        if ticket is None:
            raise CameraError("fetch without a trigger", device=self.url, request="fetch")
        t0 = time.monotonic()
        reply, data = self._request("fetch", timeout_s, camera=self.camera, ticket=ticket)
        return self._frame(reply, data, self._fault, t0)

    def _count(self, request: str, timeout_s: float):
        if self._client is None:
            raise CameraError("camera is not open", device=self.url, request=request)
        self.grabs += 1
        fault = self.faults.get(self.grabs)
        if fault == "timeout":
            time.sleep(timeout_s)
            raise CameraTimeout(f"no frame within {timeout_s:.2f} s (injected)", device=self.url,
                                request=request)
        return fault

    def _request(self, request: str, timeout_s: float, **args):
        try:
            return self._client.request(request, timeout_s=timeout_s, **args)
        except (socket.timeout, TimeoutError):
            raise CameraTimeout(f"no frame within {timeout_s:.2f} s", device=self.url,
                                request=request) from None
        except (OSError, ValueError) as exc:
            raise CameraError(f"link to the simulated camera lost: {exc}", device=self.url,
                              request=request) from None
        except RuntimeError as exc:
            raise CameraError(str(exc), device=self.url, request=request) from None

    def _frame(self, reply: dict, data: bytes, fault, t0: float) -> Frame:
        shape = tuple(int(v) for v in reply.get("shape", ()))
        if fault == "corrupt" or reply.get("status") != "complete":
            raise FrameError(f"incomplete frame (grab {self.grabs})", device=self.url,
                             request="grab")
        if reply.get("dtype") != "uint8" or len(shape) not in (2, 3) \
                or int(np.prod(shape)) != len(data):
            raise FrameError(f"malformed frame: shape {shape}, {len(data)} bytes",
                             device=self.url, request="grab")
        img = np.frombuffer(data, np.uint8).reshape(shape).copy()
        log.debug("%s: grab %d in %.0f ms", self.name, self.grabs, (time.monotonic() - t0) * 1e3)
        return Frame(image=img, timestamp_s=float(reply["timestamp_s"]), camera=self.name,
                     meta={"grab": self.grabs, "url": self.url})


def _camera_name(name: str, url: DeviceUrl) -> str:
    if name not in CAMERAS:
        raise ConfigError(f"simulated camera must be one of {', '.join(CAMERAS)}, got {name!r} "
                          f"in {url.raw!r}")
    return name


def _faults(url: DeviceUrl) -> dict[int, str]:
    unknown = sorted(set(url.query) - {"fault"})
    if unknown:
        raise ConfigError(f"unknown option {unknown[0]!r} in {url.raw!r} (known: fault)")
    return _parse_faults(url.query.get("fault", ""), url.raw)


def _sim_factory(url: DeviceUrl, name: str, **_options) -> SimCamera:
    if url.port is not None or url.path not in ("", "/"):
        raise ConfigError(f"a simulated camera is sim://NAME[?fault=...], got {url.raw!r}")
    cam = _camera_name(url.host, url)
    faults = _faults(url)
    from mocks.sim_cell import need_current
    sim = need_current(url.raw)
    sim.need("world")
    return SimCamera(sim.world_address, cam, name, faults, url=url.raw)


def _world_factory(url: DeviceUrl, name: str, **_options) -> SimCamera:
    if not url.host or url.port is None:
        raise ConfigError(f"a world camera is world://HOST:PORT/NAME, got {url.raw!r}")
    cam = _camera_name(url.path.strip("/"), url)
    return SimCamera(f"{url.host}:{url.port}", cam, name, _faults(url), url=url.raw)


register("camera", "sim", _sim_factory)
register("camera", "world", _world_factory)
