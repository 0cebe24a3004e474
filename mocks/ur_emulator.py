"""A UR controller emulator that the unmodified ur_rtde client drives.

Runs in its own process (ur_rtde's constructors hold the GIL, so an
in-process emulator would hang them) on one loopback address, with UR's fixed
ports: 30004 RTDE, 29999 dashboard, 30003 script (the uploaded script is
captured), plus a JSON-lines side channel on :data:`CONTROL_PORT` (30099) for
tests, the simulated cell and fault injection.  See docs/UR_EMULATOR.md.

    >>> with UrEmulatorProcess(noise_mm=0.03, seed=1) as emu:      # doctest: +SKIP
    ...     ctl = emu.control()
    ...     ctl.state()["tcp_pose"]           # true TCP pose, mm and rad
    ...     ctl.protective_stop()

Standalone: ``python -m mocks.ur_emulator --host 127.0.0.2`` prints one JSON
line when ready and runs until stdin closes or SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from mocks.ur_emulator_server import (CONTROL_PORT, CONTROLLER_VERSION,  # noqa: F401
                                      DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT, UR_PORTS,
                                      UrEmulatorServer)

log = logging.getLogger(__name__)


def _bindable(host: str, ports) -> bool:
    socks = []
    try:
        for port in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            socks.append(s)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def free_loopback_host(ports=UR_PORTS + (CONTROL_PORT,), tries: int = 200) -> str:
    """An unused ``127.x.y.z`` address where the emulator's ports can be bound.

    Addresses are drawn at random from 127.0.0.0/8 (not 127.0.0.1) so that
    parallel test runs rarely collide; each candidate is checked by binding
    every port.  Raises OSError when none is found.
    """
    rnd = random.SystemRandom()
    for _ in range(tries):
        host = f"127.{rnd.randint(0, 254)}.{rnd.randint(0, 254)}.{rnd.randint(2, 254)}"
        if _bindable(host, ports):
            return host
    raise OSError("no free loopback address found for the UR emulator ports")


# -- the process wrapper ------------------------------------------------------------------------
def _project_root() -> str:
    return str(Path(__file__).resolve().parents[1])


class UrEmulatorProcess:
    """Run :class:`UrEmulatorServer` in a child process.

    Parameters
    ----------
    host : str, optional
        Loopback address; default: :func:`free_loopback_host`.
    noise_mm : float
        Repeatability (ISO 9283 RP, mm) of the *true* pose; 0.03 as a UR5e.
    gain_error : float
        Relative scale error of the true position about the base origin
        (e.g. 1e-4 = 0.1 mm per metre); 0 by default.
    seed : int
        Seed of the repeatability noise.
    initial_pose : Pose or sequence of 6 (mm, rad), optional
        Start TCP pose (default: FK of the home joints).
    initial_joints : sequence of 6 (rad), optional
    stream_hz : float
        Highest RTDE output rate (the client asks 500 Hz; 250 keeps CPU low).
    control_port : int
        JSON-lines side channel port on the same host.
    pstop_unlock_delay_s : float
        A real controller refuses to unlock a protective stop for 5 s; 0 here.
    time_scale : float
        Moves (and stop ramps) take ``1/time_scale`` of their real time: speed x k,
        acceleration x k^2, the same paths (0.1-20; 1 by default).  The tests' end-to-end
        runs use it (``sim://ur?time_scale=4``) to wait less; :meth:`UrEmulatorControl.
        set_time_scale` changes it while the emulator runs.
    arm : str, optional
        The arm emulated: ``UR5e`` (default, 850 mm reach), ``UR10e`` (1300 mm),
        ``UR20`` (1750 mm); a linear move beyond its reach ends in a protective stop.
    """

    def __init__(self, host: str | None = None, *, noise_mm: float = 0.03,
                 gain_error: float = 0.0, seed: int = 0, initial_pose=None,
                 initial_joints=None, stream_hz: float = 250.0,
                 control_port: int = CONTROL_PORT, pstop_unlock_delay_s: float = 0.0,
                 arm: str | None = None, time_scale: float = 1.0):
        from mocks.ur_emulator_kin import arm_by_name
        self._auto_host = host is None
        self.host = host or ""
        self.control_port = control_port
        if initial_pose is not None and hasattr(initial_pose, "as_tuple"):
            initial_pose = list(initial_pose.as_tuple())
        self.options = {"noise_mm": float(noise_mm), "gain_error": float(gain_error),
                        "seed": int(seed), "initial_pose": initial_pose,
                        "initial_joints": None if initial_joints is None else list(initial_joints),
                        "stream_hz": float(stream_hz), "control_port": int(control_port),
                        "pstop_unlock_delay_s": float(pstop_unlock_delay_s),
                        "arm": arm_by_name(arm).name, "time_scale": float(time_scale)}
        self.proc: subprocess.Popen | None = None
        self.ready_info: dict = {}

    @property
    def url(self) -> str:
        return f"ur://{self.host}"

    def start(self, timeout_s: float = 10.0) -> "UrEmulatorProcess":
        """Start the child and return once all ports accept connections."""
        for attempt in range(5):
            if self._auto_host:
                self.host = free_loopback_host(UR_PORTS + (self.control_port,))
            err = self._start_once(timeout_s)
            if err is None:
                return self
            if not self._auto_host or "Address already in use" not in err or attempt == 4:
                from cellctl.errors import DeviceError
                raise DeviceError(f"UR emulator did not start on {self.host}: {err}",
                                  device=self.url)
        return self  # pragma: no cover

    def _start_once(self, timeout_s: float) -> str | None:
        env = dict(os.environ)
        env["PYTHONPATH"] = _project_root() + os.pathsep + env.get("PYTHONPATH", "")
        cmd = [sys.executable, "-m", "mocks.ur_emulator", "--host", self.host,
               "--options", json.dumps(self.options)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, env=env, cwd=_project_root())
        deadline = time.monotonic() + timeout_s
        line = b""
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.1)
            if r:
                line = self.proc.stdout.readline()
                break
            if self.proc.poll() is not None:
                break
        try:
            info = json.loads(line) if line else {}
        except ValueError:
            info = {}
        if not info.get("ready"):
            self.stop()
            return info.get("error") or "no ready line before the timeout"
        self.ready_info = info
        return None

    def stop(self) -> None:
        """Stop the child (disconnect ur_rtde clients first: their disconnect waits)."""
        p, self.proc = self.proc, None
        if p is None:
            return
        try:
            p.stdin.close()
        except OSError:
            pass
        try:
            p.wait(3.0)
        except subprocess.TimeoutExpired:
            p.terminate()
            try:
                p.wait(2.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if p.stdout:
            p.stdout.close()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def control(self, timeout_s: float = 2.0) -> "UrEmulatorControl":
        return UrEmulatorControl(self.host, self.control_port, timeout_s=timeout_s)

    def __enter__(self) -> "UrEmulatorProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class UrEmulatorControl:
    """Client of the emulator's JSON-lines side channel (one request, one reply line).

    Thread-safe; keeps one connection open (cheap enough to poll at 100 Hz).
    """

    def __init__(self, host: str, port: int = CONTROL_PORT, timeout_s: float = 2.0):
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._sock: socket.socket | None = None
        self._file = None
        self._lock = threading.Lock()

    def request(self, cmd: str, **args) -> dict:
        msg = json.dumps({"cmd": cmd, **args}).encode() + b"\n"
        with self._lock:
            for attempt in (0, 1):
                try:
                    if self._sock is None:
                        self._sock = socket.create_connection((self.host, self.port),
                                                              timeout=self.timeout_s)
                        self._file = self._sock.makefile("rb")
                    self._sock.sendall(msg)
                    line = self._file.readline()
                    if not line:
                        raise ConnectionError("emulator closed the control connection")
                    break
                except OSError:
                    self.close_unlocked()
                    if attempt:
                        raise
        reply = json.loads(line)
        if not reply.get("ok"):
            raise RuntimeError(f"UR emulator refused {cmd!r}: {reply.get('error')}")
        return reply

    def state(self) -> dict:
        """True TCP pose ``tcp_pose`` [x_mm, y_mm, z_mm, rx, ry, rz], ``reported_tcp_pose``,
        ``joints_rad``, ``digital_out`` (18 bools), ``digital_out_bits``, ``robot_mode``,
        ``safety_mode``, ``safety_status_bits``, ``runtime_state``, ``program_running``,
        ``moving``, ``estop_engaged``, ``time_s``."""
        return self.request("state")["state"]

    def protective_stop(self) -> None:
        self.request("protective_stop")

    def emergency_stop(self) -> None:
        self.request("emergency_stop")

    def release_estop(self) -> None:
        self.request("release_estop")

    def drop_link(self, seconds: float = 1.0, mode: str = "silent", at: str = "now") -> None:
        """Lose the link for ``seconds`` (``mode`` silent|close), ``at`` once ("now") or
        when the control script takes its next command ("command")."""
        self.request("drop_link", seconds=seconds, mode=mode, at=at)

    def set_time_scale(self, scale: float) -> None:
        """Moves (and stop ramps) take ``1/scale`` of their real time (speed x scale,
        acceleration x scale^2, same path): a fast simulated cycle for soaks.  1 = real."""
        self.request("set_time_scale", scale=float(scale))

    def restore_link(self) -> None:
        """End a link drop now (an armed one is disarmed)."""
        self.request("restore_link")

    def set_pose(self, pose) -> None:
        """Teleport the TCP (``Pose`` or 6 numbers, mm and rad); for tests only."""
        if hasattr(pose, "as_tuple"):
            pose = pose.as_tuple()
        self.request("set_pose", pose=[float(v) for v in pose])

    def captured_script(self, index: int = -1) -> str | None:
        return self.request("captured_script", index=index)["script"]

    def events(self) -> list[str]:
        return self.request("events")["events"]

    def close_unlocked(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock = self._file = None

    def close(self) -> None:
        with self._lock:
            self.close_unlocked()

    def __enter__(self) -> "UrEmulatorControl":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- standalone ---------------------------------------------------------------------------------------
def run_server(host: str, options: dict, *, watch_stdin: bool) -> int:
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: done.set())
    try:
        server = UrEmulatorServer(host, **options)
        server.start()
    except (OSError, ValueError) as exc:
        print(json.dumps({"ready": False, "host": host, "error": str(exc)}), flush=True)
        return 1
    print(json.dumps({"ready": True, "host": host, "url": f"ur://{host}", "rtde_port": RTDE_PORT,
                      "dashboard_port": DASHBOARD_PORT, "script_port": SCRIPT_PORT,
                      "control_port": server.control_port, "pid": os.getpid()}), flush=True)
    if watch_stdin:
        def watch():
            try:
                while sys.stdin.buffer.read(1):
                    pass
            except OSError:
                pass
            done.set()
        threading.Thread(target=watch, daemon=True).start()
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    server.shutdown()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mocks.ur_emulator",
                                 description="UR controller emulator for ur_rtde (loopback only)")
    ap.add_argument("--host", default=None, help="127.x.y.z address (default: a free one)")
    ap.add_argument("--noise-mm", type=float, default=0.03)
    ap.add_argument("--gain-error", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--arm", default="UR5e", help="arm emulated: UR5e, UR10e or UR20 (its reach)")
    ap.add_argument("--options", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    options = json.loads(args.options) if args.options else {
        "noise_mm": args.noise_mm, "gain_error": args.gain_error, "seed": args.seed,
        "arm": args.arm}
    host = args.host or free_loopback_host()
    return run_server(host, options, watch_stdin=args.options is not None)


if __name__ == "__main__":
    sys.exit(main())
