"""The address space: OPC 30050's nodeset for the types, the cell's instance by code.

:func:`build` adds to a started-up (``init``-ed) asyncua server:

* the OPC Foundation's ``Opc.Ua.PackML.NodeSet2.xml`` (vendored unchanged in
  ``nodeset/``, namespace :data:`~controller.opcua.model.PACKML_NS`): the data types
  (PackMLCountDataType, PackMLAlarmDataType, ProductionMaintenanceModeEnum, ...), the
  reference types (HasAlarm, HasAlarmHistory, HasStopReason, ...), the object types,
  the three state machine types with their states, StateNumbers and transitions, and
  the PackMLObjects folder under Objects;
* in the cell's namespace (:data:`~controller.opcua.model.CELL_NS`), string NodeIds
  named by their browse path (``Cell.Admin.ProdProcessedCount``): the instance
  ``Objects/PackMLObjects/Cell`` of PackMLBaseObjectType with the members this cell
  fills (PackML browse names in the PackML namespace) and the cell's own additions
  (the state number and name, the recipe and product, plain counters and the last
  cycle's result, browse names in its own namespace).

The instance is built member by member, not by asyncua's instantiate: that copies the
type's mandatory members only, among them six methods (SetUnitMode, SetMachSpeed,
SetProduct, SetParameter, RemoteCommand, SetInterlock) through which a plant system
could command the cell, which this server must not offer; and it leaves out the
optional members the cell fills (the counts, the alarms, the times).

Every variable is read-only; its Description attribute is the meaning column of the
node table (:attr:`Space.docs`, printed by ``cellctl opcua nodes`` and kept in
docs/OPCUA.md).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

from asyncua import ua

from controller.opcua import model as M

UTC = dt.timezone.utc
NO_TIME = dt.datetime(1601, 1, 1, tzinfo=UTC)     # OPC UA's zero DateTime ("unused")
V = ua.VariantType
_BASE_OBJECT = 58
_BASE_VAR, _PROPERTY, _ANALOG, _FSV_TYPE = 63, 68, 2368, 2760
_HAS_COMPONENT, _HAS_PROPERTY, _RANGE = 47, 46, 884
#: OPC 30050's nodeset, vendored unchanged (its licence and source: nodeset/LICENSE.txt)
NODESET = Path(__file__).resolve().parent / "nodeset" / "Opc.Ua.PackML.NodeSet2.xml"


@dataclass(frozen=True)
class NodeDoc:
    """One row of the node table: browse path (from ``Cell``), namespace, type, meaning."""

    path: str
    ns: str            # "PackML", "cellctl" or "0" (the OPC UA base namespace)
    type: str
    meaning: str


def markdown_table(docs: list[NodeDoc]) -> str:
    """The node table of docs/OPCUA.md (what ``cellctl opcua nodes`` prints)."""
    rows = ["| node (browse path below Objects/PackMLObjects) | ns | type | meaning |",
            "|---|---|---|---|"]
    rows += [f"| `{d.path}` | {d.ns} | {d.type} | {d.meaning} |" for d in docs]
    return "\n".join(rows) + "\n"


class Space:
    """NodeIds of the instance by key (the browse path below Cell, ``/``-separated)."""

    def __init__(self, server):
        self.server = server
        self.session = server.iserver.isession
        self.ids: dict[str, ua.NodeId] = {}
        self.vtypes: dict[str, ua.VariantType] = {}
        self.p = self.c = 0
        self.state_ids: dict[str, dict[str, ua.NodeId]] = {}
        #: (path, ns, type, meaning) of Objects/PackMLObjects/Cell and every node below it
        self.docs: list[NodeDoc] = []

    def doc(self, path: str, ns: str, typ: str, meaning: str) -> str:
        """Add the node table's row of ``path``; returns ``meaning`` (the Description)."""
        self.docs.append(NodeDoc(path, ns, typ, meaning))
        return meaning

    # -- low-level node creation -------------------------------------------------------------
    async def _add(self, item: ua.AddNodesItem) -> ua.NodeId:
        res = (await self.session.add_nodes([item]))[0]
        res.StatusCode.check()
        return res.AddedNodeId

    async def _object(self, parent: ua.NodeId, nodeid: ua.NodeId, name: ua.QualifiedName,
                      typedef: ua.NodeId, ref: int = _HAS_COMPONENT, doc: str = "") -> ua.NodeId:
        item = ua.AddNodesItem(RequestedNewNodeId=nodeid, BrowseName=name, ParentNodeId=parent,
                               ReferenceTypeId=ua.NodeId(ref), NodeClass=ua.NodeClass.Object,
                               TypeDefinition=typedef)
        item.NodeAttributes = ua.ObjectAttributes(
            DisplayName=ua.LocalizedText(name.Name), Description=ua.LocalizedText(doc or name.Name),
            EventNotifier=0, WriteMask=0, UserWriteMask=0)
        return await self._add(item)

    async def _variable(self, parent: ua.NodeId, nodeid: ua.NodeId, name: ua.QualifiedName,
                        value: ua.Variant, datatype: ua.NodeId, *, typedef: int = _BASE_VAR,
                        ref: ua.NodeId | int = _HAS_COMPONENT, rank: int = -1,
                        dims: list[int] | None = None, doc: str = "") -> ua.NodeId:
        item = ua.AddNodesItem(RequestedNewNodeId=nodeid, BrowseName=name, ParentNodeId=parent,
                               ReferenceTypeId=ref if isinstance(ref, ua.NodeId) else ua.NodeId(ref),
                               NodeClass=ua.NodeClass.Variable, TypeDefinition=ua.NodeId(typedef))
        read = ua.AccessLevel.CurrentRead.mask
        item.NodeAttributes = ua.VariableAttributes(
            DisplayName=ua.LocalizedText(name.Name), Description=ua.LocalizedText(doc or name.Name),
            Value=value, DataType=datatype, ValueRank=rank, ArrayDimensions=dims,
            AccessLevel=read, UserAccessLevel=read, WriteMask=0, UserWriteMask=0,
            Historizing=False, MinimumSamplingInterval=0.0)
        return await self._add(item)

    # -- the PackML types: the OPC Foundation's nodeset -------------------------------------
    async def load_types(self) -> None:
        """Import the vendored ``Opc.Ua.PackML.NodeSet2.xml`` (types, states, data types,
        reference types and the PackMLObjects folder) and make its structures known."""
        await self.server.import_xml(str(NODESET))
        self.p = await self.server.get_namespace_index(M.PACKML_NS)
        for sm in (M.BASE, M.MACHINE, M.EXECUTE):
            self.state_ids[sm] = {state: ua.NodeId(num, self.p)
                                  for state, (num, _) in M.STATES[sm].items()}
        await self.server.load_data_type_definitions()

    # -- the instance --------------------------------------------------------------------------
    async def var(self, parent_key: str, name: str, ns: str, vtype: ua.VariantType, value,
                  typ: str, doc: str, *, datatype: ua.NodeId | None = None, rank: int = -1,
                  dims: list[int] | None = None, prop: bool = False, ref: int | None = None,
                  typedef: int | None = None) -> ua.NodeId:
        """One variable below ``parent_key`` (``""``: the Cell object), documented."""
        key = f"{parent_key}/{name}".lstrip("/")
        nsi = {"PackML": self.p, "cellctl": self.c, "0": 0}[ns]
        nodeid = ua.NodeId(f"Cell.{key.replace('/', '.')}", self.c)
        variant = ua.Variant(value, vtype, Dimensions=dims if dims and len(dims) > 1 else None)
        self.ids[key], self.vtypes[key] = await self._variable(
            self.ids.get(parent_key, self.ids.get("")), nodeid, ua.QualifiedName(name, nsi),
            variant, datatype or ua.NodeId(vtype.value), rank=rank, dims=dims,
            typedef=typedef or (_PROPERTY if prop else _BASE_VAR),
            ref=ref or (_HAS_PROPERTY if prop else _HAS_COMPONENT),
            doc=self.doc(f"Cell/{key}", ns, typ, doc)), vtype
        return self.ids[key]

    async def obj(self, parent_key: str | None, name: str, ns: str, typedef: ua.NodeId,
                  typ: str, doc: str, ref: int = _HAS_COMPONENT) -> ua.NodeId:
        key = f"{parent_key}/{name}".lstrip("/") if parent_key is not None else ""
        nsi = {"PackML": self.p, "cellctl": self.c}[ns]
        parent = self.ids[parent_key] if parent_key is not None else ua.NodeId(72, self.p)
        nodeid = ua.NodeId(f"Cell.{key.replace('/', '.')}".rstrip("."), self.c)
        self.ids[key] = await self._object(parent, nodeid, ua.QualifiedName(name, nsi), typedef,
                                           ref=ref, doc=self.doc(f"Cell/{key}".rstrip("/"), ns, typ,
                                                                  doc))
        return self.ids[key]

    def t(self, name: str) -> ua.NodeId:
        return ua.NodeId(M.TYPE_IDS[name], self.p)


async def build(server, *, cell_name: str, alarm_history: int, commands=None) -> Space:
    """Load the PackML types and build the instance on ``server``; ``commands``:
    ``{"Stop": coroutine function, "Reset": ...}`` or None (no methods)."""
    from controller.opcua.nodes import build_instance
    sp = Space(server)
    await sp.load_types()
    sp.c = await server.register_namespace(M.CELL_NS)
    await build_instance(sp, cell_name=cell_name, alarm_history=alarm_history, commands=commands)
    return sp
