"""What of OPC 30050 (PackML over OPC UA) the server builds, as plain data.

The types come from the OPC Foundation's ``Opc.Ua.PackML.NodeSet2.xml`` (vendored in
``controller/opcua/nodeset/``, :mod:`controller.opcua.space` imports it); the numbers
below are that nodeset's NodeIds (``tests/test_opcua_server.py`` checks them against
it), which the instance refers to.  Everything here is data; nothing talks to asyncua.

PackML state numbers are the cell's own (:data:`controller.cell.machine.STATE_NUMBERS`,
the PLC's STATE register HR 29); OPC 30050 nests them in three state machines::

    BaseStateMachine   Aborting(8) | Aborted(9) | Cleared(19)
      MachineState       (in Cleared)  Stopped(2) | Stopping(7) | Clearing(1) | Running(18)
        ExecuteState       (in Running)  Idle(4) | Starting(3) | Execute(6) | Completing(16)
                                         | Complete(17) | Resetting(15) | Holding(10)
                                         | Held(11) | Unholding(12) | Suspending(13)
                                         | Suspended(5) | Unsuspending(14)
"""

from __future__ import annotations

from controller.plc_map import FaultCode, PackMLState

PACKML_NS = "http://opcfoundation.org/UA/PackML/"
CELL_NS = "urn:cellctl:opcua"
PACKML_VERSION = "TR88.00.02-2015"

# -- NodeIds (numeric, in PACKML_NS) of the nodeset's types, as OPC 30050 numbers them ------
TYPE_IDS = {
    "PackMLExecuteStateMachineType": 1,
    "PackMLMachineStateMachineType": 2,
    "PackMLBaseStateMachineType": 3,
    "PackMLStatusObjectType": 4,
    "PackMLAdminObjectType": 5,
    "PackMLBaseObjectType": 6,
}
DATATYPE_IDS = {"ProductionMaintenanceModeEnum": 11, "PackMLCountDataType": 14,
                "PackMLAlarmDataType": 15}
REFTYPE_IDS = {"HasAlarm": 22, "HasAlarmHistory": 23, "HasStopReason": 25}

#: state machine type -> {state name: (NodeId in PACKML_NS, StateNumber)}
STATES: dict[str, dict[str, tuple[int, int]]] = {
    "PackMLBaseStateMachineType": {"Aborting": (61, 8), "Aborted": (62, 9),
                                   "Cleared": (71, 19)},
    "PackMLMachineStateMachineType": {"Stopped": (53, 2), "Stopping": (54, 7),
                                      "Clearing": (55, 1), "Running": (75, 18)},
    "PackMLExecuteStateMachineType": {
        "Resetting": (27, 15), "Idle": (28, 4), "Starting": (29, 3), "Suspending": (30, 13),
        "Suspended": (31, 5), "Unsuspending": (32, 14), "Holding": (33, 10), "Held": (34, 11),
        "Unholding": (35, 12), "Execute": (36, 6), "Completing": (37, 16),
        "Complete": (38, 17)},
}
BASE, MACHINE, EXECUTE = ("PackMLBaseStateMachineType", "PackMLMachineStateMachineType",
                          "PackMLExecuteStateMachineType")

#: PackML unit modes (ProductionMaintenanceModeEnum): the cell is in Produce while the
#: PLC gives AUTO over a live link, in Maintenance otherwise; Invalid before the first read
MODES = {0: "Invalid", 1: "Produce", 2: "Maintenance", 3: "Manual"}
MODE_OF_CELL = {"AUTO": 1, "MAINTENANCE": 2}
N_MODES = len(MODES)                    # first index of StateCurrentTime[mode][state]
N_STATES = max(int(s) for s in PackMLState) + 1    # second index (0 Undefined .. 17)

#: FAULT_CODE -> alarm text (docs/PLC.md, HR 19)
FAULT_TEXT = {
    int(FaultCode.PLC_LINK_LOST): "PLC link lost (heartbeat or connection)",
    int(FaultCode.ROBOT_STOP): "robot protective / emergency stop",
    int(FaultCode.ROBOT_LINK_LOST): "robot link lost",
    int(FaultCode.CAMERA_FAILURE): "camera (or light) failure",
    int(FaultCode.CALIBRATION): "calibration missing or invalid",
    int(FaultCode.CYCLE_TIMEOUT): "cycle timeout",
    int(FaultCode.MOTION_LIMIT): "motion outside limits",
    int(FaultCode.HANDSHAKE): "PLC handshake violation",
    int(FaultCode.INTERNAL): "internal error",
}

#: PackMLAlarmDataType.Category of the cell's alarms: every cell fault stops the cell
CATEGORY_FAULT = 1


def state_path(state: str) -> tuple[str, str, str]:
    """The cell's outer state as the three PackML machines show it.

    Returns ``(base, machine, execute)`` state names; ``""`` where that machine is not
    active (MachineState outside Cleared, ExecuteState outside Running).

    >>> state_path("Execute")
    ('Cleared', 'Running', 'Execute')
    >>> state_path("Aborted")
    ('Aborted', '', '')
    """
    if state in STATES[BASE] and state != "Cleared":
        return state, "", ""
    if state in STATES[MACHINE] and state != "Running":
        return "Cleared", state, ""
    if state in STATES[EXECUTE]:
        return "Cleared", "Running", state
    raise ValueError(f"{state!r} is not a PackML state")


def fault_text(code: int) -> str:
    """The alarm text of FAULT_CODE ``code``."""
    return FAULT_TEXT.get(int(code), f"fault {int(code)}")
