"""Writes what the cell did into the address space (the server's event loop only).

:meth:`Publisher.state` writes one state change and :meth:`Publisher.result` one
cycle's result (every one, in order: from the event, never from a later snapshot, which
may already hold the next); :meth:`Publisher.refresh` writes
everything else from a :meth:`~controller.opcua.tally.CellTally.snapshot`, only the
values that changed (a subscriber is told of a change, never of a repeat).  Each
value carries the cell's time of the change as its SourceTimestamp.
"""

from __future__ import annotations

import datetime as dt

from asyncua import ua

from controller.opcua import model as M
from controller.opcua.space import NO_TIME, UTC, Space

INT32_MAX = 2 ** 31 - 1
#: UNECE code H87 (piece) as OPC UA encodes it (OPC 10000-8, EUInformation.UnitId)
PIECES = ua.EUInformation(NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact",
                          UnitId=(ord("H") << 16) | (ord("8") << 8) | ord("7"),
                          DisplayName=ua.LocalizedText("pcs"),
                          Description=ua.LocalizedText("piece"))


def utc(t: float | None) -> dt.datetime:
    return NO_TIME if not t else dt.datetime.fromtimestamp(t, UTC)


def seconds(v: float) -> int:
    """Whole seconds as Int32; OPC 30050's times roll over to 0 past 2,147,483,647."""
    return int(v) % (INT32_MAX + 1)


def alarm_value(a: dict | None, active: bool):
    if a is None:
        return ua.PackMLAlarmDataType(ID=0, Value=0, Message="", Category=0, DateTime=NO_TIME,
                                      AckDateTime=NO_TIME, Trigger=False)
    return ua.PackMLAlarmDataType(
        ID=int(a["code"]), Value=int(a["id"]), Message=f"{a['text']}: {a['message']}",
        Category=M.CATEGORY_FAULT, DateTime=utc(a["raised_at"]),
        AckDateTime=utc(a["acked_at"]), Trigger=bool(active))


class Publisher:
    """Node writes for one :class:`~controller.opcua.space.Space`."""

    def __init__(self, server, space: Space, *, recipes: dict[str, int], cfg: dict):
        self.server, self.sp = server, space
        self.recipes = dict(recipes)
        self.cfg = cfg
        self._last: dict[str, object] = {}
        self.writes = 0

    async def put(self, key: str, value, t: dt.datetime | None = None) -> None:
        """Write ``value`` to node ``key`` unless it already holds it."""
        if key not in self.sp.ids or self._last.get(key, _UNSET) == value:
            return
        self._last[key] = value
        vtype = self.sp.vtypes[key]
        dims = [len(value), len(value[0])] if vtype == ua.VariantType.Int32 and \
            isinstance(value, list) and value and isinstance(value[0], list) else None
        now = dt.datetime.now(UTC)
        dv = ua.DataValue(ua.Variant(value, vtype, Dimensions=dims), SourceTimestamp=t or now,
                          ServerTimestamp=now)
        await self.server.write_attribute_value(self.sp.ids[key], dv)
        self.writes += 1

    async def state(self, state: str, packml: int, t: dt.datetime) -> None:
        await self.put("Status/StateCurrent", int(packml), t)
        await self.put("Status/StateCurrentName", state, t)
        try:
            path = M.state_path(state)
        except ValueError:
            path = ("", "", "")
        for level, sm, name in zip(("BaseStateMachine", "BaseStateMachine/MachineState",
                                    "BaseStateMachine/MachineState/ExecuteState"),
                                   (M.BASE, M.MACHINE, M.EXECUTE), path):
            sid = self.sp.state_ids[sm].get(name) if name else None
            await self.put(f"{level}/CurrentState", ua.LocalizedText(name), t)
            await self.put(f"{level}/CurrentState/Id", sid or ua.NodeId(), t)
            await self.put(f"{level}/CurrentState/Number",
                           M.STATES[sm][name][1] if name else 0, t)

    async def refresh(self, snap: dict, t: dt.datetime | None = None) -> None:
        """Everything but the state and the result nodes, from ``snap``."""
        put = self.put
        await put("Status/UnitModeCurrent", int(snap["mode"]), t)
        await put("Status/UnitModeCurrentName", M.MODES.get(int(snap["mode"]), "Invalid"), t)
        await put("Status/MachSpeed", round(float(snap["mach_speed"]), 3), t)
        await put("Status/CurMachSpeed", round(float(snap["cur_mach_speed"]), 3), t)
        cyc = snap["cycle"] or {}
        recipe = cyc.get("recipe", "")
        await put("Status/Recipe", recipe, t)
        await put("Status/RecipeNumber", int(self.recipes.get(recipe, 0)), t)
        await put("Status/Product", str(cyc.get("product", "")), t)
        await put("Status/ProductName", self._product_name(recipe, str(cyc.get("product", ""))), t)
        await self._counts(snap, t)
        await self._alarms(snap, t)
        await self._times(snap, t)

    def _product_name(self, recipe: str, product: str) -> str:
        if recipe == "dp":
            return str(self.cfg["dp"]["products"].get(product, {}).get("name", ""))
        return ""

    async def _counts(self, snap: dict, t) -> None:
        def entries(status: tuple[str, ...]) -> list:
            return [ua.PackMLCountDataType(
                ID=int(num), Name=name, Unit=PIECES,
                Count=sum(snap["counts"].get(name, {}).get(s, 0) for s in status) % (INT32_MAX + 1),
                AccCount=sum(snap["acc"].get(name, {}).get(s, 0) for s in status) % (INT32_MAX + 1))
                for name, num in sorted(self.recipes.items(), key=lambda kv: kv[1])]
        await self.put("Admin/ProdProcessedCount", entries(("ok", "ng")), t)
        await self.put("Admin/ProdDefectiveCount", entries(("ng",)), t)
        for s, name in (("ok", "Ok"), ("ng", "Ng"), ("fault", "Fault")):
            await self.put(f"Admin/Count{name}", sum(c.get(s, 0) for c in snap["counts"].values()), t)
            await self.put(f"Admin/AccCount{name}", sum(c.get(s, 0) for c in snap["acc"].values()), t)

    async def _alarms(self, snap: dict, t) -> None:
        active_ids = {a["id"] for a in snap["alarms_active"]}
        await self.put("Admin/Alarm", [alarm_value(a, True) for a in snap["alarms_active"]], t)
        await self.put("Admin/AlarmHistory", [alarm_value(a, a["id"] in active_ids)
                                              for a in snap["alarm_history"]], t)
        sr = snap["stop_reason"]
        await self.put("Admin/StopReason", alarm_value(sr, bool(sr and sr["id"] in active_ids)), t)

    async def _times(self, snap: dict, t) -> None:
        await self.put("Admin/AccTimeSinceReset", seconds(snap["since_reset_s"]), t)
        await self.put("Admin/ModeCurrentTime", [seconds(v) for v in snap["mode_current_s"]], t)
        await self.put("Admin/ModeCumulativeTime", [seconds(v) for v in snap["mode_cumulative_s"]], t)
        await self.put("Admin/StateCurrentTime",
                       [[seconds(v) for v in row] for row in snap["state_current_s"]], t)
        await self.put("Admin/StateCumulativeTime",
                       [[seconds(v) for v in row] for row in snap["state_cumulative_s"]], t)

    async def result(self, r: dict, t) -> None:
        """Write one cycle's result (every one, in order: from the event, never from a
        later snapshot, which may already hold the next cycle's)."""
        fields = (("Cycle", int(r["cycle"])), ("Seq", int(r["seq"])), ("Recipe", r["recipe"]),
                  ("Product", str(r["product"])), ("Result", r["result"]),
                  ("ResultCode", int(r["result_code"])), ("FaultCode", int(r["fault_code"])),
                  ("Message", r["message"]), ("X_mm", r["x_mm"]), ("Y_mm", r["y_mm"]),
                  ("Theta_deg", r["theta_deg"]), ("Iterations", r["iterations"]),
                  ("Residual_mm", r["residual_mm"]), ("Residual_deg", r["residual_deg"]),
                  ("PartsFound", r["parts_found"]), ("PartsUpper", r["parts_upper"]),
                  ("CycleTime_s", round(r["cycle_s"], 4)),
                  ("VisionTime_ms", round(r["vision_ms"], 2)), ("EndedAt", utc(r["ended_at"])))
        # Cycle last: a client that waits for it to change finds the other fields written
        for name, value in fields[1:] + fields[:1]:
            await self.put(f"LastResult/{name}", value, t)


_UNSET = object()
