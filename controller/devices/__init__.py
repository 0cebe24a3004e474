"""Device layer: one Protocol per device kind, backends chosen by URL.

See :mod:`controller.devices.base` for the Protocols and
:mod:`controller.devices.registry` for the ``{scheme: factory}`` registry.
"""
