"""The address space: the PackML types of OPC 30050 and the cell's instance, by code.

:func:`build` adds to a started-up (``init``-ed) asyncua server:

* in the PackML namespace (:data:`~controller.opcua.model.PACKML_NS`), with the numeric
  NodeIds of the OPC Foundation's nodeset: the data types ProductionMaintenanceModeEnum,
  PackMLCountDataType and PackMLAlarmDataType, the reference types HasAlarm,
  HasAlarmHistory and HasStopReason, the object types PackMLBaseObjectType,
  PackMLStatusObjectType, PackMLAdminObjectType, the three state machine types with
  their states (and StateNumbers), and the PackMLObjects folder under Objects;
* in the cell's namespace (:data:`~controller.opcua.model.CELL_NS`), string NodeIds
  named by their browse path (``Cell.Admin.ProdProcessedCount``): the instance
  ``Objects/PackMLObjects/Cell`` of PackMLBaseObjectType with the members this cell
  fills (PackML browse names in the PackML namespace) and the cell's own additions
  (the state number and name, the recipe and product, plain counters and the last
  cycle's result) in its own namespace.

Every variable is read-only; its Description attribute is the meaning column of the
node table (:data:`DOCS`, printed by ``cellctl opcua nodes`` and kept in
docs/OPCUA.md).  The type nodes carry no instance declarations: the instance holds
its members (docs/OPCUA.md, "What of OPC 30050 is covered").
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

from asyncua import ua

from controller.opcua import model as M

UTC = dt.timezone.utc
NO_TIME = dt.datetime(1601, 1, 1, tzinfo=UTC)     # OPC UA's zero DateTime ("unused")
V = ua.VariantType
_BASE_OBJECT, _FOLDER, _FSM_TYPE, _STATE_TYPE = 58, 61, 2771, 2307
_BASE_VAR, _PROPERTY, _ANALOG, _FSV_TYPE = 63, 68, 2368, 2760
_HAS_COMPONENT, _HAS_PROPERTY, _ORGANIZES, _HAS_SUBTYPE = 47, 46, 35, 45
_STRUCTURE, _ENUMERATION, _UTCTIME, _EUINFO, _RANGE = 22, 29, 294, 887, 884


@dataclass(frozen=True)
class NodeDoc:
    """One row of the node table: browse path (from ``Cell``), namespace, type, meaning."""

    path: str
    ns: str            # "PackML", "cellctl" or "0" (the OPC UA base namespace)
    type: str
    meaning: str


#: (path, ns, type, meaning) of Objects/PackMLObjects/Cell and every node below it, in order
DOCS: list[NodeDoc] = []


def _doc(path: str, ns: str, typ: str, meaning: str) -> str:
    if all(d.path != path for d in DOCS):
        DOCS.append(NodeDoc(path, ns, typ, meaning))
    return meaning


class Space:
    """NodeIds of the instance by key (the browse path below Cell, ``/``-separated)."""

    def __init__(self, server):
        self.server = server
        self.session = server.iserver.isession
        self.ids: dict[str, ua.NodeId] = {}
        self.vtypes: dict[str, ua.VariantType] = {}
        self.p = self.c = 0
        self.state_ids: dict[str, dict[str, ua.NodeId]] = {}
        self._next_p = 100000      # helper nodes of the PackML namespace: clear of the nodeset's ids

    def helper_id(self) -> ua.NodeId:
        """A NodeId in the PackML namespace for a node the nodeset numbers otherwise."""
        self._next_p += 1
        return ua.NodeId(self._next_p, self.p)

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

    async def _type(self, parent: int, num: int, name: str, node_class=ua.NodeClass.ObjectType,
                    ns: int | None = None) -> ua.NodeId:
        ns = self.p if ns is None else ns
        item = ua.AddNodesItem(RequestedNewNodeId=ua.NodeId(num, ns),
                               BrowseName=ua.QualifiedName(name, ns),
                               ParentNodeId=ua.NodeId(parent), NodeClass=node_class,
                               ReferenceTypeId=ua.NodeId(_HAS_SUBTYPE))
        attrs = {ua.NodeClass.ObjectType: ua.ObjectTypeAttributes,
                 ua.NodeClass.DataType: ua.DataTypeAttributes,
                 ua.NodeClass.ReferenceType: ua.ReferenceTypeAttributes}[node_class]
        kw = {"InverseName": ua.LocalizedText(f"{name}Of")} \
            if node_class == ua.NodeClass.ReferenceType else {}
        item.NodeAttributes = attrs(DisplayName=ua.LocalizedText(name),
                                    Description=ua.LocalizedText(name), IsAbstract=False,
                                    WriteMask=0, UserWriteMask=0, **kw)
        return await self._add(item)

    # -- the PackML types ----------------------------------------------------------------------
    async def build_types(self) -> None:
        srv, p = self.server, self.p
        mode_enum = await self._type(_ENUMERATION, M.DATATYPE_IDS["ProductionMaintenanceModeEnum"],
                                     "ProductionMaintenanceModeEnum", ua.NodeClass.DataType)
        edef = ua.EnumDefinition(Fields=[ua.EnumField(Name=n, Value=v, DisplayName=ua.LocalizedText(n))
                                         for v, n in M.MODES.items()])
        await srv.get_node(mode_enum).write_data_type_definition(edef)
        await self._variable(mode_enum, self.helper_id(), ua.QualifiedName("EnumStrings", 0),
                             ua.Variant([ua.LocalizedText(n) for n in M.MODES.values()],
                                        V.LocalizedText), ua.NodeId(21), typedef=_PROPERTY,
                             ref=_HAS_PROPERTY, rank=1, dims=[len(M.MODES)])
        i32, s, b = ua.NodeId(6), ua.NodeId(12), ua.NodeId(1)
        await self._struct("PackMLAlarmDataType", 74, [
            ("ID", i32), ("Value", i32), ("Message", s), ("Category", i32),
            ("DateTime", ua.NodeId(_UTCTIME)), ("AckDateTime", ua.NodeId(_UTCTIME)),
            ("Trigger", b)])
        await self._struct("PackMLCountDataType", 69, [
            ("ID", i32), ("Name", s), ("Unit", ua.NodeId(_EUINFO)), ("Count", i32),
            ("AccCount", i32)])
        for name, num in M.REFTYPE_IDS.items():
            await self._type(_HAS_COMPONENT, num, name, ua.NodeClass.ReferenceType)
        for name in ("PackMLBaseObjectType", "PackMLStatusObjectType", "PackMLAdminObjectType"):
            await self._type(_BASE_OBJECT, M.TYPE_IDS[name], name)
        for sm in (M.BASE, M.MACHINE, M.EXECUTE):
            tid = await self._type(_FSM_TYPE, M.TYPE_IDS[sm], sm)
            self.state_ids[sm] = {}
            for state, (num, number) in M.STATES[sm].items():
                sid = await self._object(tid, ua.NodeId(num, p), ua.QualifiedName(state, p),
                                         ua.NodeId(_STATE_TYPE))
                await self._variable(sid, self.helper_id(), ua.QualifiedName("StateNumber", 0),
                                     ua.Variant(number, V.UInt32), ua.NodeId(7),
                                     typedef=_PROPERTY, ref=_HAS_PROPERTY)
                self.state_ids[sm][state] = sid
        await srv.load_data_type_definitions()

    async def _struct(self, name: str, enc_num: int, fields: list[tuple[str, ua.NodeId]]) -> None:
        p = self.p
        tid = await self._type(_STRUCTURE, M.DATATYPE_IDS[name], name, ua.NodeClass.DataType)
        item = ua.AddNodesItem(RequestedNewNodeId=ua.NodeId(enc_num, p),
                               BrowseName=ua.QualifiedName("Default Binary", 0), ParentNodeId=tid,
                               ReferenceTypeId=ua.NodeId(38), NodeClass=ua.NodeClass.Object,
                               TypeDefinition=ua.NodeId(76))
        item.NodeAttributes = ua.ObjectAttributes(DisplayName=ua.LocalizedText("Default Binary"))
        enc = await self._add(item)
        sdef = ua.StructureDefinition(
            DefaultEncodingId=enc, BaseDataType=ua.NodeId(_STRUCTURE),
            StructureType=ua.StructureType.Structure,
            Fields=[ua.StructureField(Name=n, DataType=t, ValueRank=-1, IsOptional=False)
                    for n, t in fields])
        await self.server.get_node(tid).write_data_type_definition(sdef)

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
            doc=_doc(f"Cell/{key}", ns, typ, doc)), vtype
        return self.ids[key]

    async def obj(self, parent_key: str | None, name: str, ns: str, typedef: ua.NodeId,
                  typ: str, doc: str, ref: int = _HAS_COMPONENT) -> ua.NodeId:
        key = f"{parent_key}/{name}".lstrip("/") if parent_key is not None else ""
        nsi = {"PackML": self.p, "cellctl": self.c}[ns]
        parent = self.ids[parent_key] if parent_key is not None else ua.NodeId(72, self.p)
        nodeid = ua.NodeId(f"Cell.{key.replace('/', '.')}".rstrip("."), self.c)
        self.ids[key] = await self._object(parent, nodeid, ua.QualifiedName(name, nsi), typedef,
                                           ref=ref, doc=_doc(f"Cell/{key}".rstrip("/"), ns, typ, doc))
        return self.ids[key]

    def t(self, name: str) -> ua.NodeId:
        return ua.NodeId(M.TYPE_IDS[name], self.p)


async def build(server, *, cell_name: str, alarm_history: int, commands=None) -> Space:
    """Build the types and the instance on ``server``; ``commands``: ``{"Stop": coroutine
    function, "Reset": ...}`` or None (no methods)."""
    from controller.opcua.nodes import build_instance
    sp = Space(server)
    sp.p = await server.register_namespace(M.PACKML_NS)
    sp.c = await server.register_namespace(M.CELL_NS)
    await sp._object(ua.NodeId(85), ua.NodeId(72, sp.p), ua.QualifiedName("PackMLObjects", sp.p),
                     ua.NodeId(_FOLDER), ref=_ORGANIZES,
                     doc="the PackML machines of this server (OPC 30050)")
    await sp.build_types()
    await build_instance(sp, cell_name=cell_name, alarm_history=alarm_history, commands=commands)
    return sp
