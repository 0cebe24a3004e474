"""The cell's OPC UA server (issue 13): PackML (OPC 30050) state, counts, alarms, results.

``cellctl run --opcua opc.tcp://HOST:PORT`` (or ``[opcua] url``) starts
:class:`~controller.opcua.server.OpcuaServer` in the cell process; docs/OPCUA.md lists
every node, the security rules and how to browse it with a generic client.

Modules: :mod:`~controller.opcua.settings` (the ``[opcua]`` section and the security
rule, no asyncua import), :mod:`~controller.opcua.server` (thread, event loop,
observer), :mod:`~controller.opcua.tally` (what is published, from the observer calls),
:mod:`~controller.opcua.model` (PackML numbers and NodeIds), :mod:`~controller.opcua.space`
and :mod:`~controller.opcua.nodes` (the address space), :mod:`~controller.opcua.publisher`
(node writes), :mod:`~controller.opcua.security` (users, permissions, certificate).
"""
