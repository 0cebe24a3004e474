"""The live view: display frames from every camera while the cell works (an HMI's).

One thread per camera asks :meth:`controller.cell.cameras.CameraSet.preview` for a
frame ``rate_hz`` times a second and tells the cell's observers
(``frame_grabbed(camera, frame, None)``).  A camera a cycle is using is skipped (the
cycle's own frames, with what vision found, are published by the recipe); a preview
never makes a cycle's grab wait for more than the one under way.  A camera with the
preview capability gives display images that are no inspection grabs
(:class:`~controller.devices.base.PreviewCamera`); the file camera has none (a replay
shows only what the cycles grabbed).  The rate does not depend on who watches: the
cell does the same work with no screen open as with ten.
"""

from __future__ import annotations

import logging
import threading
import time

from controller.cell.observer import notify

log = logging.getLogger(__name__)
#: previews missed in a row before the terminal is warned (the log has each first miss)
MISSED_WARN = 5


class LiveView:
    """Preview threads for ``cameras`` (a CameraSet), publishing to ``observers``.

    Parameters
    ----------
    cameras : CameraSet
    observers : list of CellObserver (the controller's; read at each frame)
    rate_hz : frames per second and camera (0: no live view)
    timeout_s : one preview's timeout
    """

    def __init__(self, cameras, observers, rate_hz: float = 5.0, timeout_s: float = 2.0):
        self.cameras, self.observers = cameras, observers
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.timeout_s = float(timeout_s)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.frames = {n: 0 for n in cameras.cameras}
        self.errors = {n: "" for n in cameras.cameras}

    def start(self) -> "LiveView":
        if self.period_s <= 0:
            return self
        for name in self.cameras.cameras:
            t = threading.Thread(target=self._run, args=(name,), daemon=True,
                                 name=f"liveview-{name}")
            t.start()
            self._threads.append(t)
        return self

    def stop(self, timeout_s: float = 3.0) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout_s)
        self._threads.clear()

    def _run(self, name: str) -> None:
        next_t = time.monotonic()
        missed = 0
        while not self._stop.is_set():
            try:
                frame = self.cameras.preview(name, self.timeout_s)
            except Exception as exc:  # a display frame: shown as missing, never a fault
                msg = f"{type(exc).__name__}: {exc}"
                missed += 1
                # one late preview on a busy PC is the log's; the terminal hears of a
                # live view that stays dark (MISSED_WARN tries in a row)
                if msg != self.errors[name] or missed == MISSED_WARN:
                    log.log(logging.WARNING if missed >= MISSED_WARN else logging.INFO,
                            "live view of %s: %s", name, msg)
                self.errors[name] = msg
                frame = None
            else:
                if frame is not None:
                    self.errors[name] = ""
                    missed = 0
            if frame is not None:
                self.frames[name] += 1
                notify(self.observers, "frame_grabbed", name, frame, None)
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t, delay = time.monotonic(), 0.0
            self._stop.wait(delay)
