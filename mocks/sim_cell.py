"""The simulated cell: one device session that every ``sim://`` backend attaches to.

``sim://`` is resolved here and nowhere else.  A :class:`SimCell` starts the
simulated devices a config names ``sim://`` (or the ``kinds`` asked for):

* the UR emulator in its own process (real RTDE / dashboard / script ports on a
  free loopback address; :mod:`mocks.ur_emulator`);
* the line PLC emulator (Modbus TCP server on 127.0.0.1, a free port; or a client
  of a ``modbus-server://`` cell; :mod:`mocks.plc_emulator`);
* the backlight controller emulator on a pseudo-terminal (:mod:`mocks.light_emulator`);
* the world server in its own process (:mod:`mocks.world_server`), which follows the
  robot's *true* pose through the emulator's side channel and renders the cameras.

While it runs it is the process's current session (:func:`current`): the registry's
``sim://`` factories (:mod:`mocks.sim_robot`, :mod:`mocks.sim_plc`,
:mod:`mocks.sim_light`, :mod:`mocks.sim_camera`) attach to it and build the real
drivers on its real-protocol endpoints (a :class:`~controller.devices.robot_ur.UrRobot`
on the emulator's address, a Modbus client of the PLC emulator, a serial light on the
pty, a camera of the world server).  The config keeps its ``sim://`` URLs; another
process gets the endpoints from :attr:`SimCell.urls` / :meth:`SimCell.resolved_config`.

    with SimCell(load_config(), seed=7) as sim:      # start() runs on enter
        with CellSession(sim.cfg) as cell:           # sim:// devices attach to ``sim``
            ...
        sim.truth_last_place()["residual_mm"]

``cellctl`` starts one through the registry (:func:`controller.devices.registry.open_simulation`,
which calls :func:`open_session`) when the config names ``sim://`` devices; nothing in
``controller/`` imports this package.  The truth is read through the ``truth_*``
accessors (tests, benchmarks, ``--json`` reports), never by the cell logic.  When the
PLC emulator requests a new cycle the world brings a new BLM (recipe 1, dp) or a new
drip batch (recipe 2, drip).  See docs/SIM_CELL.md.
"""

from __future__ import annotations

import copy
import ipaddress
import logging
import math

from cellctl.errors import CellError, ConfigError, DeviceError
from controller.devices.registry import KINDS, parse_url, simulated_kinds
from mocks.light_emulator import LightEmulator
from mocks.ur_emulator_kin import SIM_CELL_ARM, arm_by_name

log = logging.getLogger(__name__)

RECIPE_DP, RECIPE_DRIP = 1, 2
#: reply timeout of a light attached to the world: the emulator tells the world each level
#: before it replies (a loopback round trip a real controller does not make), so a busy
#: moment of the simulation is not taken for a mute light
WORLD_LIGHT_TIMEOUT_S = 2.0
#: ``sim://ur?...`` options: emulator options, by type
UR_OPTIONS = {"noise_mm": float, "gain_error": float, "seed": int, "host": str,
              "stream_hz": float, "pstop_unlock_delay_s": float, "arm": str,
              "time_scale": float}

_SESSIONS: list["SimCell"] = []      # started sessions, the current one last


def current() -> "SimCell | None":
    """The simulated cell the ``sim://`` factories attach to (the last one started)."""
    return _SESSIONS[-1] if _SESSIONS else None


def need_current(url: str) -> "SimCell":
    """:func:`current`, or a ConfigError naming ``url`` when no simulated cell runs."""
    sim = current()
    if sim is None:
        raise ConfigError(f"{url} is a simulated device, but no simulated cell runs in this "
                          "process: cellctl starts one when the config names sim:// devices; "
                          "in code: with mocks.sim_cell.SimCell(cfg): ...")
    return sim


def open_session(cfg: dict, **options) -> "SimCell":
    """Start a :class:`SimCell` for ``cfg`` (the registry's entry point)."""
    return SimCell(cfg, **options).start()


def check_loopback(host: str, what: str, allow_external: bool = False) -> None:
    """Refuse a non-loopback address unless explicitly allowed."""
    if allow_external:
        return
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = host == "localhost"
    if not ok:
        raise ConfigError(f"{what} {host!r} is not a loopback address; simulated devices bind "
                          "loopback only unless --allow-external is given")


def ur_options(url: str, key: str = "robot.url") -> dict:
    """The emulator options of a ``sim://ur?...`` URL (ConfigError on a bad one)."""
    u = parse_url(url, key=key)
    if u.host not in ("ur", "") or u.port is not None or u.path not in ("", "/"):
        raise ConfigError(f"the simulated robot is sim://ur[?options], got {url!r}", key=key)
    out = {}
    for k, v in u.query.items():
        if k not in UR_OPTIONS:
            raise ConfigError(f"unknown option {k!r} in {url!r} (known: "
                              f"{', '.join(UR_OPTIONS)})", key=key)
        try:
            out[k] = UR_OPTIONS[k](v)
        except ValueError:
            raise ConfigError(f"{k}={v!r} in {url!r} is not a valid "
                              f"{UR_OPTIONS[k].__name__}", key=key) from None
    if "arm" in out:        # one spelling per model, a clear error for an unknown one
        try:
            out["arm"] = arm_by_name(out["arm"]).name
        except ConfigError as exc:
            raise ConfigError(f"{exc} in {url!r}", key=key) from None
    return out


class SimCell:
    """The simulated cell as one device session.

    Parameters
    ----------
    cfg : dict
        A loaded config (:func:`controller.config.load_config`).  Its ``sim://`` URLs
        stay as they are; the devices they name are started here.
    kinds : iterable of str, optional
        Device kinds to simulate (``robot``, ``plc``, ``camera``, ``light``); default:
        every kind the config names ``sim://`` (cameras: any camera).
    seed : int
        Seeds the world (poses, offsets, scenes) and the robot's noise.
    noise_mm, gain_error : float
        The emulated robot's repeatability (ISO 9283 RP; 0.03 as a UR5e) and relative
        scale error; a ``sim://ur?noise_mm=..`` query option wins.
    arm : str
        The UR model the emulator emulates, whose reach it enforces (``UR5e`` 850 mm,
        ``UR10e`` 1300 mm, ``UR20`` 1750 mm); default
        :data:`mocks.ur_emulator_kin.SIM_CELL_ARM`, the arm the cell's poses need.  A
        ``sim://ur?arm=..`` query option wins.
    world : dict, optional
        :class:`mocks.world.WorldSettings` fields (e.g. ``{"detection_noise_px": 0.1}``).
    plc_policy : mocks.plc_emulator.EmulatorPolicy, optional
        What the PLC emulator requests (default: from the ``sim://plc?...`` query).
    plc_requests : dict, optional
        ``recipes``, ``products``, ``cycles`` laid over the policy (``cellctl run``'s
        ``--recipe``, ``--product``, ``--cycles``).
    with_plc : bool
        False: no PLC emulator even when the config's PLC is ``sim://``.
    robot_host : str, optional
        Loopback address of the UR emulator (default: a free one).
    plc_host, plc_port : str, int
        Where the PLC emulator serves (port 0: a free one).
    plc_cell_url : str, optional
        ``modbus-server://IP:PORT``: the PLC emulator is a client of a cell that serves.
    allow_external : bool
        Allow binding addresses other than loopback.
    """

    def __init__(self, cfg: dict, *, kinds=None, seed: int = 0, noise_mm: float = 0.03,
                 gain_error: float = 0.0, arm: str | None = None,
                 world: dict | None = None, plc_policy=None,
                 plc_requests: dict | None = None, with_plc: bool = True,
                 robot_host: str | None = None, plc_host: str = "127.0.0.1", plc_port: int = 0,
                 plc_cell_url: str | None = None, allow_external: bool = False):
        self.cfg = cfg
        wanted = set(simulated_kinds(cfg) if kinds is None else kinds)
        unknown = wanted - set(KINDS)
        if unknown:
            raise ConfigError(f"unknown device kinds {sorted(unknown)} (known: {', '.join(KINDS)})")
        if not with_plc:
            wanted.discard("plc")
        self.kinds = frozenset(wanted)
        self.seed = int(seed)
        self.noise_mm, self.gain_error = float(noise_mm), float(gain_error)
        self.arm = arm_by_name(arm or SIM_CELL_ARM).name
        self.world_settings = dict(world or {})
        self.plc_policy, self.plc_requests = plc_policy, dict(plc_requests or {})
        self.robot_host, self.plc_host, self.plc_port = robot_host, plc_host, int(plc_port)
        self.plc_cell_url, self.allow_external = plc_cell_url, allow_external
        self.ur = None             # mocks.ur_emulator.UrEmulatorProcess
        self.plc = None            # mocks.plc_emulator.PlcEmulator
        self.light = None          # mocks.light_emulator.LightEmulator (tracked)
        self.world = None          # mocks.world_server.WorldClient (truth, world commands)
        self.world_address: str | None = None
        self._world_proc = None
        self.running = False

    # -- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> "SimCell":
        """Start every simulated device of :attr:`kinds`; this becomes :func:`current`."""
        if self.running:
            return self
        try:
            self._start()
        except (DeviceError, OSError) as exc:
            self.stop()
            raise DeviceError(f"the simulated cell did not start: {exc}") from None
        except BaseException:
            self.stop()
            raise
        self.running = True
        _SESSIONS.append(self)
        log.info("simulated cell up: %s", self.urls)
        return self

    def _start(self) -> None:
        if self.robot_host is not None:
            check_loopback(self.robot_host, "robot host", self.allow_external)
        if "plc" in self.kinds and self.plc_cell_url is None:
            check_loopback(self.plc_host, "PLC host", self.allow_external)
        if "robot" in self.kinds:
            self._start_robot()
        if "light" in self.kinds:
            self._start_light()
        if "camera" in self.kinds:
            from mocks.world_server import WorldClient, WorldProcess
            settings = {"seed": self.seed, **self.world_settings}
            settings.setdefault("product", str(self.cfg.get("dp", {}).get("product_default", "1")))
            self._world_proc = WorldProcess(self.cfg, settings,
                                            self.ur.host if self.ur else None).start()
            self.world_address = self._world_proc.address
            self.world = WorldClient(self.world_address, timeout_s=10.0)
        if "plc" in self.kinds:
            self._start_plc()

    def _start_robot(self) -> None:
        from mocks.ur_emulator import UrEmulatorProcess
        opts = {"noise_mm": self.noise_mm, "gain_error": self.gain_error, "seed": self.seed,
                "arm": self.arm}
        url = self.cfg["robot"]["url"]
        if parse_url(url).scheme == "sim":
            opts.update(ur_options(url))
        host = opts.pop("host", None) or self.robot_host
        if host is not None:
            check_loopback(host, "robot host", self.allow_external)
        home = self.cfg.get("dp", {}).get("home_pose") or [400.0, -450.0, 400.0, 180.0, 0.0, 0.0]
        init = [float(v) for v in home[:3]] + [math.radians(float(v)) for v in home[3:]]
        self.ur = UrEmulatorProcess(host, initial_pose=init, **opts).start()

    def _start_light(self) -> None:
        channels = 4
        url = self.cfg["light"]["url"]
        if parse_url(url).scheme == "sim":
            q = parse_url(url).query
            try:
                channels = int(q.get("channels", 4))
            except ValueError:
                raise ConfigError(f"channels={q['channels']!r} is not a number in {url!r}",
                                  key="light.url") from None
        self.light = _TrackedLight(channels).start()
        self.light.on_level = self._forward_light

    def _start_plc(self) -> None:
        from mocks.plc_emulator import EmulatorPolicy, PlcEmulator
        policy = self.plc_policy
        if policy is None:
            url = self.cfg["plc"]["url"]
            query = parse_url(url).query if parse_url(url).scheme == "sim" else {}
            policy = EmulatorPolicy.from_query(query)
        for key, value in self.plc_requests.items():
            if key not in ("recipes", "products", "cycles"):
                raise ConfigError(f"unknown PLC request {key!r} (recipes, products, cycles)")
            setattr(policy, key, tuple(int(v) for v in value) if key != "cycles"
                    else (int(value) if value else None))
        role = "client" if self.plc_cell_url else "server"
        self.plc = PlcEmulator(policy, role=role, host=self.plc_host, port=self.plc_port,
                               cell_url=self.plc_cell_url,
                               unit_id=int(self.cfg.get("plc", {}).get("unit_id", 1)),
                               on_new_cycle=self._on_new_cycle).start()

    def stop(self) -> None:
        """Stop everything (idempotent)."""
        if self in _SESSIONS:
            _SESSIONS.remove(self)
        self.running = False
        for attr in ("plc", "world", "_world_proc", "light", "ur"):
            dev = getattr(self, attr)
            setattr(self, attr, None)
            if dev is None:
                continue
            try:
                dev.close() if attr == "world" else dev.stop()
            except Exception:  # stopping the rest matters more
                log.exception("stopping the simulated %s failed", attr.strip("_"))
        self.world_address = None

    def __enter__(self) -> "SimCell":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- endpoints ----------------------------------------------------------------------------------
    @property
    def urls(self) -> dict:
        """The real-protocol endpoints of the running devices (for another process, the
        ``cellctl sim`` line): ``robot`` (``ur://127.x.y.z``), ``robot_control`` (the
        emulator's side channel), ``plc`` (``modbus-tcp://127.0.0.1:P``; None in client
        role, then ``plc_client_of``), ``light`` (``serial:///dev/pts/N``), ``world``
        (``HOST:PORT``) and ``cameras`` (``{name: "world://HOST:PORT/NAME"}``)."""
        out: dict = {}
        if self.ur is not None:
            out["robot"] = self.ur.url
            out["robot_control"] = f"{self.ur.host}:{self.ur.control_port}"
        if self.plc is not None:
            out["plc"] = self.plc.url if self.plc.role == "server" else None
            if self.plc.role == "client":
                out["plc_client_of"] = self.plc_cell_url
        if self.light is not None:
            out["light"] = self.light.url + (f"?timeout_s={WORLD_LIGHT_TIMEOUT_S:g}"
                                             if self.world is not None else "")
        if self.world_address is not None:
            out["world"] = self.world_address
            out["cameras"] = {name: camera_url(c["url"], name, self.world_address)
                              for name, c in self.cfg.get("cameras", {}).items()
                              if parse_url(c["url"]).scheme == "sim"}
        return out

    def resolved_config(self) -> dict:
        """A copy of :attr:`cfg` with each ``sim://`` URL replaced by the running device's
        real-protocol endpoint, for a process that has no session (JSON-able)."""
        cfg = copy.deepcopy(self.cfg)
        urls = self.urls
        for kind in ("robot", "plc", "light"):
            if parse_url(cfg[kind]["url"]).scheme == "sim" and urls.get(kind):
                cfg[kind]["url"] = urls[kind]
        for name, url in urls.get("cameras", {}).items():
            cfg["cameras"][name]["url"] = url
        return cfg

    def need(self, what: str):
        """The running device ``what`` (``ur``, ``plc``, ``light``, ``world``) for a
        ``sim://`` factory; ConfigError when this session does not simulate it."""
        dev = getattr(self, what)
        if dev is None:
            kind = {"ur": "robot", "world": "camera"}.get(what, what)
            raise ConfigError(f"the simulated cell runs no simulated {kind} (it simulates "
                              f"{', '.join(sorted(self.kinds)) or 'nothing'})")
        return dev

    # -- hooks ---------------------------------------------------------------------------------------
    def _on_new_cycle(self, seq: int, recipe: int, product: int) -> None:
        if self.world is None:
            return
        try:
            self.world.command("new_batch" if recipe == RECIPE_DRIP else "new_cycle")
        except (OSError, RuntimeError) as exc:
            log.warning("sim cell: world did not take the new cycle: %s", exc)

    def _forward_light(self, levels: list[int]) -> None:
        ch = int(self.cfg.get("drip", {}).get("light_channel", 1))
        if self.world is not None and 1 <= ch <= len(levels):
            self.world.command("set_light", level=int(levels[ch - 1]))

    # -- world commands (simulation only) --------------------------------------------------------------
    def _need(self):
        if self.world is None:
            raise CellError("the simulated cell runs no world (start it with its cameras)")
        return self.world

    def new_cycle(self) -> None:
        """A new BLM at the station (random pose)."""
        self._need().command("new_cycle")

    def new_batch(self) -> None:
        """A new drip batch on the conveyor."""
        self._need().command("new_batch")

    def set_product(self, product: str) -> None:
        self._need().command("set_product", product=str(product))

    def set_detection_noise(self, px: float) -> None:
        self._need().command("set", detection_noise_px=float(px))

    def inject_camera_fault(self, camera: str, kind: str, count: int = 1, hold_s: float = 5.0,
                            shift_px=(9.0, 0.0)) -> None:
        """Arm a fault on the next ``count`` grabs of ``camera``: "timeout" (no answer for
        ``hold_s``), "corrupt" (an incomplete frame) or "shift" (the plate corner drawn
        ``shift_px`` away: a bad detection that calibration must reject)."""
        self._need().command("fault", camera=camera, kind=kind, count=int(count),
                             hold_s=float(hold_s), shift_px=[float(v) for v in shift_px])

    def robot_control(self):
        """The UR emulator's side channel (fault injection: protective_stop, drop_link...)."""
        if self.ur is None:
            raise CellError("no emulated robot in this simulated cell")
        return self.ur.control()

    def operator(self):
        """The simulated person at the cell (:class:`mocks.sim_operator.SimOperator`)."""
        from mocks.sim_operator import SimOperator
        return SimOperator(self)

    def calibration_truth(self, wiz, cam: str, res) -> dict:
        """Truth figures of a camera's fit for a calibration report
        (:func:`mocks.sim_operator.calibration_truth`)."""
        from mocks.sim_operator import calibration_truth
        return calibration_truth(self, wiz, cam, res)

    def calibrate(self, cameras=None, output=None, stream=None, settings=None,
                  product=None) -> dict:
        """Run the calibration wizard in ``--auto`` on this cell (the simulated operator
        hangs the drip part and points at it); returns the wizard's summary (see
        docs/WIZARD.md) and writes the calibration file and missing models."""
        from controller.wizard import Prompter, Wizard
        from controller.wizard_common import WizardSettings
        if not self.running:
            raise CellError("the simulated cell is not running (call start())")
        if settings is None:   # this is the simulated cell: its sim_* speeds apply
            settings = WizardSettings.from_config(self.cfg, simulated=True)
        wiz = Wizard(self.cfg, Prompter(auto=True, stream=stream), cameras=cameras,
                     output=output, settings=settings, product=product)
        wiz.operator = self.operator()
        summary = wiz.run()
        summary.pop("_results", None)
        return summary

    # -- truth (tests, benchmarks, --json reports; never the cell logic) -----------------------------------
    def truth(self) -> dict:
        """The world's whole truth (see :meth:`mocks.world.World.truth`)."""
        return self._need().truth()

    def truth_last_place(self) -> dict | None:
        """``{"residual_mm", "residual_deg", "corner_errors_mm", "plate_pose", "target_pose"}``
        of the last plate released on the BLM (true largest corner distance), or None."""
        return self.truth()["last_place"]

    def truth_last_pick(self) -> dict | None:
        """``{"picked", "on_top", "grasp_error_mm", "ok"}`` of the last drip pick, or None;
        ``ok`` = truly on top and grasped within 2 mm of its grasp point."""
        return self.truth()["last_pick"]

    def truth_camera(self, name: str):
        """The true :class:`mocks.world.CameraModel` of a world camera (dp1, dp2, drip)."""
        from mocks.world_geometry import CameraModel
        cams = self.truth()["cameras"]
        if name not in cams:
            raise CellError(f"no simulated camera {name!r} (have {', '.join(cams)})")
        return CameraModel.from_dict(cams[name])

    def truth_mapping_error_mm(self, name: str, pixel_to_base, n: int = 9) -> float:
        """Largest error (mm) over the camera's field of view between a fitted
        ``pixel_to_base((N, 2) px) -> (N, 2) mm`` and the true mapping."""
        from mocks.world_geometry import mapping_error_mm
        return mapping_error_mm(self.truth_camera(name), pixel_to_base, n)


def camera_url(url: str, name: str, world_address: str) -> str:
    """``sim://NAME[?...]`` of the config -> ``world://HOST:PORT/NAME[?...]``, the same
    camera for a process without the session."""
    u = parse_url(url)
    query = "&".join(f"{k}={v}" for k, v in u.query.items())
    return f"world://{world_address}/{u.host or name}" + (f"?{query}" if query else "")


class _TrackedLight(LightEmulator):
    """The light emulator, telling the world each level it sets (before it replies)."""

    on_level = None

    def handle(self, line: str) -> str:
        reply = super().handle(line)
        if reply == "OK" and self.on_level is not None:
            try:
                self.on_level(list(self.levels))
            except Exception as exc:  # the light still answers; the world logs it
                log.warning("sim cell: cannot forward the light level: %s", exc)
        return reply
