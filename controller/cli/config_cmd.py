"""``cellctl config``: print the embedded default, check a file."""

from __future__ import annotations

import json

from controller.cli.common import add_config_option
from controller.config import default_config_text, load_config, redacted


def register(sub) -> None:
    p = sub.add_parser("config", help="show or check the cell configuration")
    s = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    d = s.add_parser("default", help="print the embedded default config (the simulated cell)")
    d.set_defaults(func=_default)
    c = s.add_parser("check", help="validate a config file and print it resolved (secrets hidden)")
    add_config_option(c)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=_check)


def _default(args) -> int:
    print(default_config_text(), end="")
    return 0


def _check(args) -> int:
    cfg = redacted(load_config(args.config))
    if args.json:
        print(json.dumps(cfg, indent=2))
    else:
        print(f"{cfg['_source']}: OK")
    return 0
