"""Backlight controller emulator on a pseudo-terminal, speaking the Light Protocol.

The protocol (also in docs/DEVICES.md): ASCII lines ending in CR LF.

==========================  =============================  ===========================
request                     reply                          meaning
==========================  =============================  ===========================
``SET <ch> <level>``        ``OK``                         level 0-255 on channel ch
``GET <ch>``                ``LEVEL <ch> <level>``         read back
``ID?``                     ``ID <text>``                  identify
anything wrong              ``ERR <code> <text>``          1 syntax, 2 channel, 3 level
==========================  =============================  ===========================

Channels are 1-based.  Fault injection: :meth:`LightEmulator.set_fault` with
``"mute"`` (no answer), ``"garbage"`` (random bytes instead of a reply) or
``None``; ``delay_s`` delays every reply.
"""

from __future__ import annotations

import logging
import os
import select
import termios
import threading
import tty

import numpy as np

log = logging.getLogger(__name__)


class LightEmulator:
    """A ``channels``-channel backlight controller on a pty (thread)."""

    def __init__(self, channels: int = 4, *, ident: str = "cellctl-light-emulator 1.0",
                 seed: int = 7):
        self.channels = int(channels)
        self.levels = [0] * self.channels
        self.ident = ident
        self.fault: str | None = None
        self.delay_s = 0.0
        self.requests: list[str] = []
        self._rng = np.random.default_rng(seed)
        self._master = self._slave = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.port: str | None = None

    def start(self) -> "LightEmulator":
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave, termios.TCSANOW)   # no echo, no line editing
        self.port = os.ttyname(self._slave)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True, name="light-emulator")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def set_fault(self, fault: str | None) -> None:
        if fault not in (None, "mute", "garbage"):
            raise ValueError(f"unknown light fault {fault!r}")
        self.fault = fault

    @property
    def url(self) -> str:
        return f"serial://{self.port}"

    def _run(self) -> None:
        buf = b""
        while not self._stop.is_set():
            r, _, _ = select.select([self._master], [], [], 0.05)
            if not r:
                continue
            try:
                data = os.read(self._master, 1024)
            except OSError:
                return
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                reply = self.handle(line.decode("ascii", "replace").strip())
                if self.fault == "mute":
                    continue
                if self.fault == "garbage":
                    reply = bytes(self._rng.integers(0, 256, 12, dtype=np.uint8)).decode("latin-1")
                if self.delay_s:
                    self._stop.wait(self.delay_s)
                os.write(self._master, (reply + "\r\n").encode("latin-1"))

    def handle(self, line: str) -> str:
        """One request line -> one reply line (without CR LF)."""
        self.requests.append(line)
        parts = line.split()
        if parts == ["ID?"]:
            return f"ID {self.ident}"
        if not parts or parts[0] not in ("SET", "GET") or len(parts) != (3 if parts[0] == "SET" else 2):
            return "ERR 1 syntax"
        try:
            nums = [int(p) for p in parts[1:]]
        except ValueError:
            return "ERR 1 syntax"
        ch = nums[0]
        if not 1 <= ch <= self.channels:
            return f"ERR 2 channel {ch} out of 1..{self.channels}"
        if parts[0] == "GET":
            return f"LEVEL {ch} {self.levels[ch - 1]}"
        if not 0 <= nums[1] <= 255:
            return f"ERR 3 level {nums[1]} out of 0..255"
        self.levels[ch - 1] = nums[1]
        return "OK"
