"""The cell's instance of PackMLBaseObjectType: every node, its type and its meaning.

The calls below are the node table of docs/OPCUA.md (``cellctl opcua nodes`` prints it
from :attr:`controller.opcua.space.Space.docs`, which these calls fill).  Paths are below
``Objects/PackMLObjects/Cell``; ``ns`` PackML is OPC 30050's namespace, cellctl the
cell's own additions, 0 the OPC UA base namespace.
"""

from __future__ import annotations

from asyncua import ua

from controller.opcua import model as M
from controller.opcua.space import (_ANALOG, _BASE_OBJECT, _FSV_TYPE, _RANGE, NO_TIME, V,
                                    Space)

P, C, Z = "PackML", "cellctl", "0"
SPEED_RANGE = ua.Range(Low=0.0, High=120.0)


async def build_instance(sp: Space, *, cell_name: str, alarm_history: int,
                         commands: dict | None) -> None:
    p = sp.p
    await sp.obj(None, "Cell", C, sp.t("PackMLBaseObjectType"), "PackMLBaseObjectType",
                 "the cell as a PackML machine (OPC 30050 PackMLBaseObjectType)")
    await sp.var("", "PackMLVersion", P, V.String, M.PACKML_VERSION, "String (property)",
                 "the PackML version the state model follows", prop=True)
    await sp.var("", "TagID", P, V.String, cell_name, "String (property)",
                 "the cell's name (`cell.name`)", prop=True)
    await _status(sp, p)
    await _admin(sp, p, alarm_history)
    await _state_machines(sp, commands)
    await _result(sp)
    if commands:
        await sp.var("", "LastCommand", C, V.String, "", "String",
                     "the last Stop or Reset called: when, by which user, accepted or "
                     "refused, and what the cell does")


async def _status(sp: Space, p: int) -> None:
    await sp.obj("", "Status", P, sp.t("PackMLStatusObjectType"), "PackMLStatusObjectType",
                 "state, mode, speed, recipe and product")
    await sp.var("Status", "UnitModeCurrent", P, V.Int32, 0, "ProductionMaintenanceModeEnum",
                 "the unit mode: 1 Produce while the PLC gives AUTO over a live link, "
                 "2 Maintenance otherwise, 0 Invalid before the first PLC read",
                 datatype=ua.NodeId(M.DATATYPE_IDS["ProductionMaintenanceModeEnum"], p))
    await sp.var("Status", "UnitSupportedModes", P, V.NodeId,
                 ua.NodeId(M.DATATYPE_IDS["ProductionMaintenanceModeEnum"], p),
                 "NodeId (property)", "the enumeration of the modes (ProductionMaintenanceModeEnum)",
                 prop=True)
    for name, doc in (("MachSpeed", "the cell's speed, parts per minute: 60 / the median cycle "
                                    "time of the last 20 OK cycles (what it does when the PLC "
                                    "asks back to back); the cell has no speed setpoint"),
                      ("CurMachSpeed", "parts processed (OK or NG) in the last 60 s, per "
                                       "minute")):
        await sp.var("Status", name, P, V.Float, 0.0, "Float (AnalogItemType)", doc,
                     typedef=_ANALOG)
        await sp.var(f"Status/{name}", "EURange", Z, V.ExtensionObject, SPEED_RANGE,
                     "Range (property)", "0 to 120 parts per minute",
                     datatype=ua.NodeId(_RANGE), prop=True)
    for name in ("EquipmentBlocked", "EquipmentStarved"):
        await sp.var("Status", name, P, V.Boolean, False, "Boolean",
                     "always false: the cell does not see its neighbours (the line PLC does)")
    await sp.var("Status", "StateCurrent", C, V.Int32, 2, "Int32",
                 "the PackML state number of the cell (as the PLC's STATE register HR 29)")
    await sp.var("Status", "StateCurrentName", C, V.String, "Stopped", "String",
                 "the state's name as the cell's machine has it (Idle, Execute, Aborted, ...)")
    await sp.var("Status", "UnitModeCurrentName", C, V.String, M.MODES[0], "String",
                 "the unit mode's name (Produce, Maintenance, Invalid)")
    await sp.var("Status", "Recipe", C, V.String, "", "String",
                 "the recipe of the cycle in progress or the last one (dp, drip)")
    await sp.var("Status", "RecipeNumber", C, V.Int32, 0, "Int32",
                 "its PLC RECIPE number (1 dp, 2 drip; 0 none yet)")
    await sp.var("Status", "Product", C, V.String, "", "String",
                 "its product: the PLC's PRODUCT number as text (dp: the "
                 "`[dp.products.N]` key; the drip recipe does not use it)")
    await sp.var("Status", "ProductName", C, V.String, "", "String",
                 "the product's name (dp: `dp.products.N.name`, e.g. 65-inch)")


async def _admin(sp: Space, p: int, alarm_history: int) -> None:
    count_t = ua.NodeId(M.DATATYPE_IDS["PackMLCountDataType"], p)
    alarm_t = ua.NodeId(M.DATATYPE_IDS["PackMLAlarmDataType"], p)
    has = {k: ua.NodeId(v, p) for k, v in M.REFTYPE_IDS.items()}
    await sp.obj("", "Admin", P, sp.t("PackMLAdminObjectType"), "PackMLAdminObjectType",
                 "counts, times, alarms and the stop reason")
    await sp.var("Admin", "ProdProcessedCount", P, V.ExtensionObject, [],
                 "PackMLCountDataType[]",
                 "one entry per recipe (ID: its PLC RECIPE number, Name: dp / drip, Unit: "
                 "pieces): Count the cycles that ended OK or NG since the server started, "
                 "AccCount the same over the whole cycle log (never reset)",
                 datatype=count_t, rank=1, dims=[0])
    await sp.var("Admin", "ProdDefectiveCount", P, V.ExtensionObject, [],
                 "PackMLCountDataType[]", "the same for the cycles that ended NG",
                 datatype=count_t, rank=1, dims=[0])
    await sp.var("Admin", "Alarm", P, V.ExtensionObject, [], "PackMLAlarmDataType[]",
                 "the active fault (the cell holds one at a time): ID the FAULT_CODE, Value "
                 "the alarm's sequence number, Message its text and the cell's message, "
                 "Category 1 (fault: the cell stopped), DateTime raised, AckDateTime when "
                 "the reset (Clearing) began, Trigger true; empty when no fault is active",
                 datatype=alarm_t, rank=1, dims=[0], ref=has["HasAlarm"])
    await sp.var("Admin", "AlarmExtent", P, V.Int32, 1, "Int32",
                 "the most alarms Alarm holds (1)")
    await sp.var("Admin", "AlarmHistory", P, V.ExtensionObject, [], "PackMLAlarmDataType[]",
                 "the faults since the server started, newest first (Trigger false once "
                 "cleared)", datatype=alarm_t, rank=1, dims=[0], ref=has["HasAlarmHistory"])
    await sp.var("Admin", "AlarmHistoryExtent", P, V.Int32, int(alarm_history), "Int32",
                 "the most entries AlarmHistory holds (`opcua.alarm_history`)")
    await sp.var("Admin", "StopReason", P, V.ExtensionObject, _no_alarm(), "PackMLAlarmDataType",
                 "the fault that last stopped the cell (ID 0: none since the server started)",
                 datatype=alarm_t, ref=has["HasStopReason"])
    await sp.var("Admin", "StopReasonExtent", P, V.Int32, 1, "Int32", "1 (one stop reason)")
    await sp.var("Admin", "AccTimeSinceReset", P, V.Int32, 0, "Int32",
                 "seconds since the counters were reset (the server's start)")
    zeros = [0] * M.N_MODES
    grid = [[0] * M.N_STATES for _ in range(M.N_MODES)]
    for name, doc in (("ModeCurrentTime", "seconds in the current unit mode, indexed by mode "
                                          "number (the other modes 0)"),
                      ("ModeCumulativeTime", "seconds in each unit mode since the reset")):
        await sp.var("Admin", name, P, V.Int32, zeros, f"Int32[{M.N_MODES}]", doc, rank=1,
                     dims=[M.N_MODES])
    for name, doc in (("StateCurrentTime", "seconds in the current state, at [mode][state "
                                           "number] (the others 0)"),
                      ("StateCumulativeTime", "seconds in each state of each mode since the "
                                              "reset, at [mode][state number]")):
        await sp.var("Admin", name, P, V.Int32, grid, f"Int32[{M.N_MODES}][{M.N_STATES}]", doc,
                     rank=2, dims=[M.N_MODES, M.N_STATES])
    for name, doc in (("CountOk", "cycles that ended OK since the server started"),
                      ("CountNg", "cycles that ended NG since the server started"),
                      ("CountFault", "cycles that faulted since the server started"),
                      ("AccCountOk", "cycles that ended OK in the whole cycle log (never "
                                     "reset while the log is kept)"),
                      ("AccCountNg", "the same for NG"),
                      ("AccCountFault", "the same for faulted cycles")):
        await sp.var("Admin", name, C, V.Int32, 0, "Int32", doc + " (all recipes)")


async def _state_machines(sp: Space, commands: dict | None) -> None:
    levels = (("BaseStateMachine", M.BASE, "Aborting, Aborted or Cleared (every other state)"),
              ("BaseStateMachine/MachineState", M.MACHINE,
               "in Cleared: Stopped, Stopping, Clearing or Running (the states of a cycle)"),
              ("BaseStateMachine/MachineState/ExecuteState", M.EXECUTE,
               "in Running: Resetting, Idle, Starting, Execute, Completing, Complete, "
               "Holding, Held, Unholding"))
    for path, sm, doc in levels:
        parent, _, name = path.rpartition("/")
        await sp.obj(parent, name, P, sp.t(sm), sm, f"OPC 30050 state machine: {doc}")
        cur = f"{path}/CurrentState"
        await sp.var(path, "CurrentState", Z, V.LocalizedText, ua.LocalizedText(""),
                     "LocalizedText (FiniteStateVariableType)",
                     "the state's name; empty while this machine is not active",
                     typedef=_FSV_TYPE)
        await sp.var(cur, "Id", Z, V.NodeId, ua.NodeId(), "NodeId (property)",
                     "the state object in the state machine type (null while not active)",
                     prop=True)
        await sp.var(cur, "Number", Z, V.UInt32, 0, "UInt32 (property)",
                     "the state's StateNumber (PackML number; Cleared 19, Running 18; 0 while "
                     "not active)", prop=True)
        await sp.var(path, "AvailableStates", Z, V.NodeId, list(sp.state_ids[sm].values()),
                     "NodeId[]", "the states of this machine", rank=1,
                     dims=[len(sp.state_ids[sm])])
        await sp.var(path, "AvailableTransitions", Z, V.NodeId, [], "NodeId[]",
                     "empty: the cell lists no transitions (its type's are in the nodeset)",
                     rank=1, dims=[0])
    if commands:
        ms = sp.ids["BaseStateMachine/MachineState"]
        node = sp.server.get_node(ms)
        for name, doc in (("Stop", "the operator screen's Stop (controller.cell.commands): as "
                                   "the PLC's STOP, latched until Reset (or the screen's "
                                   "Unhold): a cycle in progress holds (robot stopped), "
                                   "between cycles the cell goes to Stopped. Only an "
                                   "authenticated user (`[opcua.users]`); BadInvalidState "
                                   "when refused"),
                          ("Reset", "the screen's Reset: releases that Stop; in Aborted the "
                                    "PLC's FAULT_RESET edge (Clearing; needs a live PLC "
                                    "link). Only an authenticated user; BadInvalidState when "
                                    "there is nothing to reset")):
            key = f"BaseStateMachine/MachineState/{name}"
            sp.ids[key] = (await node.add_method(
                ua.NodeId(f"Cell.{key.replace('/', '.')}", sp.c), ua.QualifiedName(name, sp.p),
                commands[name], [], [])).nodeid
            sp.doc(f"Cell/{key}", P, "Method", doc)


async def _result(sp: Space) -> None:
    await sp.obj("", "LastResult", C, ua.NodeId(_BASE_OBJECT), "BaseObjectType",
                 "the last cycle that ended (its fields change together)")
    rows = (("Cycle", V.UInt32, 0, "the cell's cycle number since start; changes with every "
                                  "result (subscribe to it)"),
            ("Seq", V.Int32, 0, "the PLC's SEQ of that cycle"),
            ("Recipe", V.String, "", "dp or drip"),
            ("Product", V.String, "", "its product"),
            ("Result", V.String, "", "ok, ng or fault"),
            ("ResultCode", V.Int32, 0, "RESULT_CODE: 1 OK; NG 100 target not found, 101 part "
                                       "not found, 102 not converged, 103 no pickable part, "
                                       "104 part rejected; 0 when faulted"),
            ("FaultCode", V.Int32, 0, "FAULT_CODE (docs/PLC.md); 0 unless faulted"),
            ("Message", V.String, "", "why it was NG or faulted"),
            ("X_mm", V.Double, 0.0, "x of the placed plate (dp) or of the grasp (drip), robot "
                                    "base frame, mm"),
            ("Y_mm", V.Double, 0.0, "y of the same, mm"),
            ("Theta_deg", V.Double, 0.0, "rotation of the same about base z, degrees"),
            ("Iterations", V.Int32, 0, "alignment moves (dp)"),
            ("Residual_mm", V.Double, 0.0, "largest plate-to-target corner distance measured "
                                           "after the last alignment (dp), mm"),
            ("Residual_deg", V.Double, 0.0, "plate-to-target angle measured (dp), degrees"),
            ("PartsFound", V.Int32, 0, "parts found (drip)"),
            ("PartsUpper", V.Int32, 0, "parts judged on top (drip)"),
            ("CycleTime_s", V.Double, 0.0, "from the PLC's CYCLE_REQ to DONE (or the fault), s"),
            ("VisionTime_ms", V.Double, 0.0, "vision processing of the cycle (grabs not "
                                             "included), ms"),
            ("EndedAt", V.DateTime, NO_TIME, "when it ended (UTC)"))
    for name, vtype, value, doc in rows:
        typ = {V.UInt32: "UInt32", V.Int32: "Int32", V.String: "String", V.Double: "Double",
               V.DateTime: "DateTime"}[vtype]
        await sp.var("LastResult", name, C, vtype, value, typ, doc)


def _no_alarm():
    return ua.PackMLAlarmDataType(ID=0, Value=0, Message="", Category=0, DateTime=NO_TIME,
                                  AckDateTime=NO_TIME, Trigger=False)

