"""Cell configuration: a TOML file validated on load.

The embedded default (``controller/default_config.toml``) is the simulated
cell.  :func:`load_config` merges a user file over nothing (a user file must
be complete where it sets a section; missing keys take the schema default),
checks every key against :data:`SCHEMA`, and raises
:class:`~cellctl.errors.ConfigError` naming the file, the dotted key and
what is wrong.  The result is a plain nested ``dict`` (``cfg["robot"]["url"]``).

Schema entries are :class:`Field` objects; a section whose schema is a
:class:`Table` holds any number of named sub-tables of one shape
(``[cameras.dp1]``, ``[cameras.dp2]``).
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable

from controller.devices.registry import check_url
from controller.opcua.security import check_hash
from controller.opcua.settings import check_url as check_opcua_url
from cellctl.errors import ConfigError

_MISSING = object()


@dataclass(frozen=True)
class Field:
    """One config key.

    kind: "str", "int", "float", "bool", "floats" (list of numbers),
    "strs", "url:<device kind>", "any".
    """

    kind: str
    default: Any = _MISSING
    min: float | None = None
    max: float | None = None
    length: int | None = None
    choices: tuple | None = None
    secret: bool = False
    doc: str = ""
    check: Callable[[Any], str | None] | None = None


@dataclass(frozen=True)
class Table:
    """A section holding named sub-tables, all of the shape ``fields``."""

    fields: dict
    doc: str = ""
    required: tuple = ()


def _empty_or_pose(v) -> str | None:
    if len(v) not in (0, 6):
        return f"must be [] or a pose of 6 numbers, got {len(v)}"
    return None


SCHEMA: dict[str, Any] = {
    "cell": {
        "name": Field("str", "sim-cell"),
        "data_dir": Field("str", "var", doc="calibration, log and images live here "
                                            "(relative to the config file)"),
        "calibration": Field("str", "calibration.json", doc="relative to data_dir"),
        "log_db": Field("str", "cycles.sqlite", doc="relative to data_dir"),
        "image_budget_mb": Field("float", 500.0, min=0),
        "cycle_timeout_s": Field("float", 30.0, min=1, max=3600),
        "log_file": Field("str", "log/cellctl.log",
                          doc="the full log of `cellctl run` and `cellctl calibrate`, rotated "
                              "(relative to data_dir; \"\" = none)"),
        "log_level": Field("str", "DEBUG", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                           doc="lowest level written to log_file (the terminal shows WARNING "
                               "and above; `cellctl --log-level` changes that)"),
        "log_max_mb": Field("float", 5.0, min=0.1, max=1000,
                            doc="log_file is rotated at this size"),
        "log_backups": Field("int", 5, min=0, max=100,
                             doc="rotated log files kept (cellctl.log.1 ... .N)"),
    },
    "plc": {
        "url": Field("url:plc", "sim://plc"),
        "unit_id": Field("int", 1, min=0, max=255),
        "poll_ms": Field("int", 20, min=5, max=1000),
        "heartbeat_timeout_s": Field("float", 2.0, min=0.1, max=60),
        "ready_timeout_s": Field("float", 1.0, min=0.05, max=60),
        "ack_timeout_s": Field("float", 10.0, min=0.1, max=3600),
        "timeout_s": Field("float", 0.25, min=0.01, max=30, doc="one Modbus request"),
        "retries": Field("int", 1, min=0, max=10, doc="application-level retries per poll"),
        "stale_after_s": Field("float", 1.0, min=0.05, max=60,
                               doc="server role: no client write for this long = link lost"),
        "password": Field("str", "", secret=True, doc="for gateways that need one"),
    },
    "robot": {
        "url": Field("url:robot", "sim://ur"),
        "workspace_min_mm": Field("floats", [-1500.0, -1500.0, -100.0], length=3),
        "workspace_max_mm": Field("floats", [1500.0, 1500.0, 1500.0], length=3),
        "speed_mm_s": Field("float", 250.0, min=1, max=3000),
        "accel_mm_s2": Field("float", 1200.0, min=1, max=20000),
        "vacuum_do": Field("int", 0, min=0, max=17),
        "max_correction_mm": Field("float", 10.0, min=0),
        "max_correction_deg": Field("float", 5.0, min=0),
    },
    "cameras": Table({
        "url": Field("url:camera"),
        "timeout_s": Field("float", 2.0, min=0.01, max=60),
        "retries": Field("int", 2, min=0, max=20),
        "role": Field("str", "dp", choices=("dp", "drip")),
    }),
    "light": {
        "url": Field("url:light", "sim://light"),
        "channel": Field("int", 1, min=1, max=16),
        "level": Field("int", 128, min=0, max=255),
    },
    # -- recipes (owned by the cell controller; documented in docs/CONTROLLER.md) --
    "dp": {
        "product_default": Field("str", "1", doc="product used when the PLC sends PRODUCT 0"),
        "home_pose": Field("floats", [400.0, -450.0, 400.0, 180.0, 0.0, 0.0], length=6,
                           doc="park pose out of the cameras' view (target is located here)"),
        "feed_pose": Field("floats", [0.0, -850.0, 102.0, 180.0, 0.0, 0.0], length=6,
                           doc="TCP at grip height over the plate at the feed"),
        "approach_mm": Field("float", 100.0, min=0, max=1000,
                             doc="vertical approach/retract distance at feed and station"),
        "inspection_pose": Field("floats", [800.0, 0.0, 67.0, 180.0, 0.0, 0.0], length=6,
                                 doc="plate held above the BLM under the cameras"),
        "place_drop_mm": Field("float", 15.0, min=0, max=500,
                               doc="vertical descent from the aligned pose to place"),
        "tolerance_mm": Field("float", 0.05, min=0.001, max=10,
                              doc="largest plate-to-target corner distance accepted"),
        "tolerance_deg": Field("float", 0.005, min=0.0001, max=5,
                               doc="plate-to-target angle accepted"),
        "max_iterations": Field("int", 5, min=1, max=50, doc="alignment moves at most"),
        "divergence_factor": Field("float", 1.5, min=1.0, max=100,
                                   doc="a residual this many times the previous one "
                                       "(and above tolerance) is divergence, NG 102"),
        "max_fit_error_mm": Field("float", 0.5, min=0.01, max=100,
                                  doc="two corners whose distance disagrees with the "
                                      "product's geometry by more: part/target not found"),
        "speed_mm_s": Field("float", 500.0, min=1, max=3000, doc="transfer moves"),
        "approach_speed_mm_s": Field("float", 100.0, min=1, max=3000,
                                     doc="approach, descent, lift and alignment moves"),
        "accel_mm_s2": Field("float", 2500.0, min=1, max=20000),
        "vacuum_settle_s": Field("float", 0.2, min=0, max=10,
                                 doc="dwell after switching vacuum on/off"),
        "settle_s": Field("float", 0.0, min=0, max=10,
                          doc="dwell after an alignment move before grabbing"),
        "search_angle_deg": Field("float", 5.0, min=0.1, max=180,
                                  doc="corner search range +- about the taught angle"),
        "min_score": Field("float", 0.5, min=0, max=1, doc="corner match score accepted"),
        "max_angle_spread_deg": Field("float", 0.4, min=0.01, max=180,
                                      doc="the cameras' match angles (the part's rotation "
                                          "since teaching) must agree within this"),
        "candidates": Field("int", 3, min=1, max=10,
                            doc="matches kept per camera; the combination that fits the "
                                "product geometry best is taken"),
        "match_workers": Field("int", 2, min=0, max=16,
                               doc="worker processes matching the corner cameras at once "
                                   "(0: in the cell process, one camera after the other)"),
        "search_radius_mm": Field("float", 8.0, min=0.5, max=1000,
                                  doc="corner search window (+- around where it is expected) "
                                      "for the target and for the plate after a correction"),
        "first_search_radius_mm": Field("float", 70.0, min=0.5, max=1000,
                                        doc="window of the plate's first locate (the grip "
                                            "offset is unknown: +-3 deg turns a corner 1 m "
                                            "from the centre by 52 mm)"),
        "first_search_min_radius_px": Field("float", 30.0, min=8, max=200,
                                            doc="the plate's first locate (whole field) "
                                                "searches from the coarsest pyramid level "
                                                "where the template's radius is still this "
                                                "(the later, narrow locates: 40 px)"),
        "inspection_follows_target": Field("bool", True,
                                           doc="shift the inspection pose by the located "
                                               "target's offset from nominal"),
        "target_outline_px": Field("float", 2.5, min=0, max=20,
                                   doc="the target (BLM) is located on its back-plate "
                                       "outline: only template points within this of the "
                                       "taught corner's two arms, shape score alone; "
                                       "0 = the target template as taught (hybrid score)"),
        "products": Table({
            "name": Field("str", doc='e.g. "65-inch"'),
            "size_mm": Field("floats", length=2, doc="plate length x width"),
            "inspection_pose": Field("floats", [], check=_empty_or_pose,
                                     doc="overrides dp.inspection_pose ([] = use it)"),
            "calibration": Field("str", "", doc="calibration file for this product's "
                                                "camera positions (relative to "
                                                "cell.data_dir; empty = cell.calibration)"),
            "cameras": Table({
                "plate_corner_mm": Field("floats", length=2,
                                         doc="plate corner this camera sees, plate frame "
                                             "(origin plate centre, x along the length)"),
                "target_corner_mm": Field("floats", length=2,
                                          doc="BLM corner this camera sees, target frame "
                                              "(the frame the plate frame must coincide "
                                              "with when placed)"),
                "view_centre_mm": Field("floats", length=2,
                                        doc="base x, y of the camera's optical axis at "
                                            "this product's servo position"),
                "plate_model": Field("str", doc="corner model of the plate "
                                                "(relative to cell.data_dir)"),
                "target_model": Field("str", doc="corner model of the BLM corner"),
            }, required=()),
        }, doc="product variants keyed by PLC PRODUCT number"),
    },
    "drip": {
        "camera": Field("str", "drip", doc="camera name in [cameras]"),
        "light_channel": Field("int", 1, min=1, max=16),
        "light_level": Field("int", 160, min=0, max=255),
        "light_settle_s": Field("float", 0.05, min=0, max=5),
        "model": Field("str", "models/drip.npz", doc="drip template (relative to "
                                                    "cell.data_dir)"),
        "min_score": Field("float", 0.6, min=0, max=1, doc="match score accepted"),
        "judge": Field("str", "intersection", choices=("intersection", "paper"),
                       doc="layer judge of vision.drip"),
        "max_bend_deg": Field("float", 0.0, min=0, max=180,
                              doc="a part bent more is scrap (NG 104 when only scrap); "
                                  "0 = the model's own scrap limit"),
        "home_pose": Field("floats", [300.0, 450.0, 350.0, 180.0, 0.0, 0.0], length=6,
                           doc="park pose out of the drip camera's view"),
        "pick_approach_mm": Field("float", 60.0, min=0, max=1000),
        "pick_z_mm": Field("float", 8.0, min=-100, max=1500,
                           doc="TCP z at the grasp (conveyor surface + part)"),
        "grasp_rz_offset_deg": Field("float", 0.0, min=-360, max=360,
                                     doc="tool rotation at image angle 0"),
        "place_pose": Field("floats", [0.0, 650.0, 150.0, 180.0, 0.0, 0.0], length=6,
                            doc="TCP pose over the output where the part is released"),
        "speed_mm_s": Field("float", 400.0, min=1, max=3000),
        "approach_speed_mm_s": Field("float", 100.0, min=1, max=3000),
        "accel_mm_s2": Field("float", 2000.0, min=1, max=20000),
        "vacuum_settle_s": Field("float", 0.1, min=0, max=10),
        "view_centre_mm": Field("floats", [650.0, 700.0], length=2,
                                doc="base x, y of the drip camera's optical axis on the "
                                    "conveyor (the simulated cell places its camera there)"),
    },
    "calibration": {
        "speed_mm_s": Field("float", 250.0, min=1, max=3000,
                            doc="the calibration wizard's moves (grid, rotations, verify)"),
        "accel_mm_s2": Field("float", 1200.0, min=1, max=20000),
        "settle_s": Field("float", 0.02, min=0, max=10, doc="dwell after each move"),
        "sim_speed_mm_s": Field("float", 0.0, min=0, max=3000,
                                doc="used instead of speed_mm_s only when the wizard runs "
                                    "the embedded simulated cell (0 = speed_mm_s); never "
                                    "on a real robot"),
        "sim_accel_mm_s2": Field("float", 0.0, min=0, max=20000,
                                 doc="likewise for accel_mm_s2 (0 = accel_mm_s2)"),
        "grid_n": Field("int", 3, min=2, max=10, doc="grid columns over the field of view"),
        "grid_rows": Field("int", 3, min=0, max=10,
                           doc="grid rows (0 = by the image's aspect: 3 for 4 columns on 4:3)"),
        "angles_deg": Field("floats", [40.0, -40.0],
                            doc="rotations about the mark (largest the cell allows)"),
        "rotate_points": Field("int", 9, min=1, max=100,
                               doc="grid points at which every angle is repeated"),
        "verify_poses": Field("int", 3, min=0, max=50),
    },
    "hmi": {
        "enabled": Field("bool", False, doc="serve the operator screen while `cellctl run` runs"),
        "bind": Field("str", "127.0.0.1", doc="address the screen listens on"),
        "port": Field("int", 8080, min=0, max=65535),
        "view": Field("str", "loopback", choices=("loopback", "open", "login"),
                      doc="who may view without a login"),
        "preview_hz": Field("float", 8.0, min=0, max=30, doc="live view frames per camera"),
        "session_minutes": Field("float", 480.0, min=1, max=10080),
        "login_attempts": Field("int", 5, min=1, max=100),
        "login_window_s": Field("float", 60.0, min=1, max=3600),
        "tls_cert": Field("str", "", doc="PEM certificate (relative to data_dir)"),
        "tls_key": Field("str", "", doc="PEM key (relative to data_dir)"),
        "users": Table({
            "role": Field("str", choices=("operator", "engineer")),
            "password": Field("str", secret=True, check=lambda v: _password_hash(v)),
        }, doc="screen users keyed by name (`cellctl hmi add-user`)"),
    },
    "opcua": {
        "url": Field("str", "", check=check_opcua_url,
                     doc="opc.tcp://HOST:PORT of the cell's OPC UA server (docs/OPCUA.md); "
                         "\"\" = none (`cellctl run --opcua URL` also starts it)"),
        "application_uri": Field("str", "", doc="the server's application URI (\"\" = "
                                                "urn:cellctl:CELL.NAME); the certificate "
                                                "must carry it"),
        "certificate": Field("str", "opcua/server_cert.der",
                             doc="the server's certificate (DER, relative to data_dir), "
                                 "written by `cellctl opcua make-cert`"),
        "private_key": Field("str", "opcua/server_key.pem",
                             doc="its private key (PEM, relative to data_dir)"),
        "client_certificates": Field("str", "opcua/clients",
                                     doc="folder of the client certificates: trusted/ "
                                         "(accepted on Sign&Encrypt) and rejected/"),
        "anonymous": Field("bool", True, doc="anonymous sessions may read and subscribe"),
        "commands": Field("bool", False, doc="offer the Stop and Reset methods to "
                                             "authenticated users"),
        "alarm_history": Field("int", 100, min=1, max=10000,
                               doc="faults kept in Admin.AlarmHistory"),
        "users": Table({
            "password_hash": Field("str", secret=True, check=check_hash,
                                   doc="scrypt hash of `cellctl opcua hash-password`"),
        }, doc="users who may log in (and call Stop / Reset when commands is on)"),
    },
}


def _password_hash(v: str) -> str | None:
    """None when ``v`` is a hash of `cellctl hmi add-user`, else why not."""
    from controller.hmi.auth import parse_hash
    try:
        parse_hash(v)
    except ConfigError as exc:
        return str(exc)
    return None

DEFAULT_CONFIG_NAME = "default_config.toml"


def default_config_text() -> str:
    """The embedded default configuration (the simulated cell), as TOML text."""
    return resources.files("controller").joinpath(DEFAULT_CONFIG_NAME).read_text("utf-8")


def load_config(path: str | Path | None = None) -> dict:
    """Load and validate a config file, or the embedded default if ``path`` is None."""
    if path is None:
        text, label, base = default_config_text(), "<embedded default>", Path.cwd()
    else:
        p = Path(path)
        try:
            text = p.read_text("utf-8")
        except FileNotFoundError:
            raise ConfigError("config file not found", path=str(p)) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read config file: {exc}", path=str(p)) from None
        label, base = str(p), p.resolve().parent
    return parse_config(text, label=label, base_dir=base)


def parse_config(text: str, *, label: str = "<config>", base_dir: Path | None = None) -> dict:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", path=label) from None
    cfg = _validate(raw, SCHEMA, label, "")
    cfg["_source"] = label
    cfg["_base_dir"] = str(base_dir or Path.cwd())
    return cfg


def _validate(raw: Any, schema: Any, label: str, prefix: str) -> Any:
    if isinstance(schema, Field):
        return _check_field(raw, schema, label, prefix)
    if isinstance(schema, Table):
        if not isinstance(raw, dict):
            raise ConfigError("must be a table of named entries", path=label, key=prefix)
        out = {}
        for name, sub in raw.items():
            out[name] = _validate(sub, schema.fields, label, f"{prefix}.{name}")
        for name in schema.required:
            if name not in out:
                raise ConfigError(f"entry {name!r} is required", path=label, key=prefix)
        return out
    # a plain section: dict of key -> schema
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError("must be a table", path=label, key=prefix or None)
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        raise ConfigError(f"unknown key {unknown[0]!r} (known: {', '.join(sorted(schema))})",
                          path=label, key=f"{prefix}.{unknown[0]}".lstrip("."))
    out = {}
    for key, sub in schema.items():
        dotted = f"{prefix}.{key}".lstrip(".")
        if key in raw:
            out[key] = _validate(raw[key], sub, label, dotted)
        elif isinstance(sub, Field):
            if sub.default is _MISSING:
                raise ConfigError("required key is missing", path=label, key=dotted)
            out[key] = copy.deepcopy(sub.default)
        elif isinstance(sub, Table):
            out[key] = {}
        else:
            out[key] = _validate({}, sub, label, dotted)
    return out


def _check_field(v: Any, f: Field, label: str, key: str) -> Any:
    def bad(msg: str):
        raise ConfigError(msg, path=label, key=key)

    kind = f.kind
    if kind == "any":
        return v
    if kind == "str" or kind.startswith("url:"):
        if not isinstance(v, str):
            bad(f"must be a string, got {type(v).__name__}")
        if kind.startswith("url:"):
            check_url(kind[4:], v, key=f"{label}:{key}")
    elif kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            bad(f"must be an integer, got {v!r}")
    elif kind == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            bad(f"must be a finite number, got {v!r}")
        v = float(v)
    elif kind == "bool":
        if not isinstance(v, bool):
            bad(f"must be true or false, got {v!r}")
    elif kind in ("floats", "strs"):
        if not isinstance(v, list):
            bad(f"must be a list, got {type(v).__name__}")
        if kind == "floats":
            if not all(isinstance(a, (int, float)) and not isinstance(a, bool)
                       and math.isfinite(a) for a in v):
                bad(f"must be a list of finite numbers, got {v!r}")
            v = [float(a) for a in v]
        elif not all(isinstance(a, str) for a in v):
            bad(f"must be a list of strings, got {v!r}")
        if f.length is not None and len(v) != f.length:
            bad(f"must have {f.length} entries, got {len(v)}")
    else:  # pragma: no cover - schema bug
        raise AssertionError(kind)
    if f.choices is not None and v not in f.choices:
        bad(f"must be one of {', '.join(map(str, f.choices))}, got {v!r}")
    if kind in ("int", "float"):
        if f.min is not None and v < f.min:
            bad(f"must be >= {f.min}, got {v}")
        if f.max is not None and v > f.max:
            bad(f"must be <= {f.max}, got {v}")
    if f.check is not None:
        msg = f.check(v)
        if msg:
            bad(msg)
    return v


def redacted(cfg: dict, schema: Any = None) -> dict:
    """A copy of ``cfg`` with every secret field replaced by ``"***"``."""
    schema = SCHEMA if schema is None else schema
    out = {}
    for k, v in cfg.items():
        sub = schema.get(k) if isinstance(schema, dict) else None
        if isinstance(sub, Field):
            out[k] = "***" if (sub.secret and v) else v
        elif isinstance(sub, Table) and isinstance(v, dict):
            out[k] = {n: redacted(t, sub.fields) for n, t in v.items()}
        elif isinstance(sub, dict) and isinstance(v, dict):
            out[k] = redacted(v, sub)
        else:
            out[k] = v
    return out


def resolve_path(cfg: dict, relative: str) -> Path:
    """A path from the config, relative to ``cell.data_dir`` (itself relative
    to the config file's folder)."""
    base = Path(cfg.get("_base_dir", "."))
    data_dir = Path(cfg["cell"]["data_dir"])
    if not data_dir.is_absolute():
        data_dir = base / data_dir
    p = Path(relative)
    return p if p.is_absolute() else data_dir / p


def override_devices(cfg: dict, *, plc: str | None = None, robot: str | None = None,
                     cameras: list[str] | None = None, light: str | None = None) -> dict:
    """Apply ``--plc/--robot/--camera NAME=URL/--light`` overrides, validated."""
    cfg = copy.deepcopy(cfg)
    if plc:
        check_url("plc", plc, key="--plc")
        cfg["plc"]["url"] = plc
    if robot:
        check_url("robot", robot, key="--robot")
        cfg["robot"]["url"] = robot
    if light:
        check_url("light", light, key="--light")
        cfg["light"]["url"] = light
    for spec in cameras or []:
        name, sep, url = spec.partition("=")
        if not sep or not name:
            raise ConfigError(f"--camera wants NAME=URL, got {spec!r}", key="--camera")
        check_url("camera", url, key=f"--camera {name}")
        if name not in cfg["cameras"]:
            cfg["cameras"][name] = _validate({"url": url}, SCHEMA["cameras"].fields, "--camera",
                                             f"cameras.{name}")
        else:
            cfg["cameras"][name]["url"] = url
    return cfg
