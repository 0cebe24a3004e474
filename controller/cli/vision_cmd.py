"""``cellctl vision``: teach and find with both vision cores.

The corner matcher's commands live in :mod:`controller.cli.vision_corner`,
the drip locator's in :mod:`controller.cli.vision_drip`; each exposes
``register(subparsers)`` for this group.
"""

from __future__ import annotations

import importlib

GROUP_MODULES = ("controller.cli.vision_corner", "controller.cli.vision_drip")


def register(sub) -> None:
    p = sub.add_parser("vision", help="teach and run the vision cores on image files")
    s = p.add_subparsers(dest="vision_command", metavar="ACTION", required=True)
    for name in GROUP_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(s)
