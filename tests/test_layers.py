"""The import graph's layers hold: the pure packages know nothing of the controller,
the controller knows nothing of the simulated devices (``mocks`` is reached only through
the registry's module-name strings), and the error tree knows nothing of the PLC."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

from cellctl import errors
from controller.faults import FAULT_BY_ERROR, fault_code_for
from controller.plc_map import FaultCode


def _modules_loaded_by(stmt: str) -> set[str]:
    code = f"import sys; {stmt}; print('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, timeout=60).stdout
    return {m.split(".")[0] for m in out.split()}


@pytest.mark.parametrize("stmt", [
    "import vision.corner.search, vision.corner.model, vision.drip.api, vision.optics",
    "import calib.calibfile, calib.planar, calib.handeye, calib.alignment",
    "import cellctl.errors",
])
def test_the_pure_packages_load_nothing_of_the_controller_or_the_mocks(stmt):
    loaded = _modules_loaded_by(stmt)
    assert "controller" not in loaded and "mocks" not in loaded, sorted(loaded)


#: every controller module a command, the cell or a device backend loads
CONTROLLER_IMPORTS = (
    "import controller.cli, controller.cli.run_cmd, controller.cli.calibrate_cmd, "
    "controller.cli.sim_cmd, controller.cli.robot_cmd, controller.cli.plc_cmd, "
    "controller.cell.session, controller.cell.runner, controller.cell.inject, "
    "controller.wizard, controller.wizard_dp, controller.wizard_drip, "
    "controller.devices.robot_ur, controller.devices.plc_modbus, "
    "controller.devices.light_serial, controller.devices.camera_file, "
    "controller.devices.camera_opencv, controller.cell.status, controller.cell.liveview, "
    "controller.cell.commands, controller.cell.verify, controller.hmi.server, "
    "controller.hmi.app, controller.cli.hmi_cmd, controller.opcua.server, "
    "controller.opcua.space, controller.opcua.nodes, controller.opcua.publisher, "
    "controller.cli.opcua_cmd; "
    "from controller.cli import build_parser; build_parser()")


def test_loading_the_whole_controller_loads_nothing_of_the_mocks():
    loaded = _modules_loaded_by(CONTROLLER_IMPORTS)
    assert "controller" in loaded and "mocks" not in loaded, sorted(loaded)


def test_no_controller_module_imports_the_mocks():
    offenders = []
    for path in sorted((ROOT / "controller").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names
                          if n == "mocks" or n.startswith("mocks.")]
    assert not offenders, offenders


def test_sim_backends_are_reached_only_through_the_registrys_module_names():
    from controller.devices import registry
    sims = {k: m for k, m in registry.BACKEND_MODULES.items() if m.startswith("mocks.")}
    assert {kind for kind, scheme in sims if scheme == "sim"} == set(registry.KINDS)
    assert all(not m.startswith("mocks.") for (k, s), m in registry.BACKEND_MODULES.items()
               if s != "sim" and s != "world")
    assert registry.SIMULATION_MODULE.startswith("mocks.")


def test_the_error_tree_carries_no_plc_fault_codes():
    for name in dir(errors):
        cls = getattr(errors, name)
        if isinstance(cls, type) and issubclass(cls, errors.CellError):
            assert "fault_code" not in vars(cls), name


def test_every_error_maps_to_the_fault_code_of_its_most_specific_class():
    assert fault_code_for(errors.RobotStopped("estop")) == FaultCode.ROBOT_STOP
    assert fault_code_for(errors.RobotConnectionError("gone")) == FaultCode.ROBOT_LINK_LOST
    assert fault_code_for(errors.CameraTimeout("late")) == FaultCode.CAMERA_FAILURE
    assert fault_code_for(errors.LightTimeout("late")) == FaultCode.CAMERA_FAILURE
    assert fault_code_for(errors.PlcConnectionError("gone")) == FaultCode.PLC_LINK_LOST
    assert fault_code_for(errors.CalibrationError("stale")) == FaultCode.CALIBRATION
    assert fault_code_for(errors.MotionLimitError("far")) == FaultCode.MOTION_LIMIT
    assert fault_code_for(errors.HandshakeError("seq")) == FaultCode.HANDSHAKE
    assert fault_code_for(errors.CycleTimeout("slow")) == FaultCode.CYCLE_TIMEOUT
    assert fault_code_for(errors.ModelError("bad")) == FaultCode.INTERNAL
    assert fault_code_for(KeyError("x")) == FaultCode.INTERNAL


def test_no_class_in_the_fault_table_is_shadowed_by_a_base_listed_before_it():
    for i, (cls, _) in enumerate(FAULT_BY_ERROR):
        for base, _ in FAULT_BY_ERROR[:i]:
            assert not issubclass(cls, base), (cls, base)
