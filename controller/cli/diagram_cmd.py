"""``cellctl diagram``: the cell's state diagram (mermaid), generated from the machines."""

from __future__ import annotations

import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("diagram", help="print the state diagram (mermaid) generated "
                                              "from the state machine")
    p.add_argument("--markdown", action="store_true",
                   help="print docs/STATE_MACHINE.md (mermaid in a markdown page)")
    p.set_defaults(func=run)


def run(args) -> int:
    from controller.cell.diagram import mermaid, state_machine_markdown
    sys.stdout.write(state_machine_markdown() if args.markdown else mermaid())
    return 0
