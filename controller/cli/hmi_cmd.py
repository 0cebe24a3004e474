"""``cellctl hmi add-user``: a user of the operator screen, written into a config file.

    cellctl hmi add-user NAME --role operator|engineer --config FILE [--password-stdin]

The password is asked twice on the terminal (or read as one line from stdin with
``--password-stdin``) and stored only as a salted scrypt hash in a ``[hmi.users.NAME]``
table of FILE (an existing user of that name is replaced).  The file is checked as a
whole before it is replaced (atomically); nothing is written when it would not load.
"""

from __future__ import annotations

import getpass
import os
import re
import sys
import tempfile
from pathlib import Path

from cellctl.errors import ConfigError
from controller.cli.common import write_out

NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def register(subparsers) -> None:
    p = subparsers.add_parser("hmi", help="the operator screen: its users")
    sub = p.add_subparsers(dest="hmi_command", metavar="ACTION", required=True)
    a = sub.add_parser("add-user", help="add (or replace) a user of the operator screen")
    a.add_argument("name", help="user name (letters, digits, _ and -)")
    a.add_argument("--role", required=True, choices=("operator", "engineer"),
                   help="operator: stop, reset, hold, acknowledge; engineer: also "
                        "calibration verify, recipe and product select")
    a.add_argument("--config", "-c", required=True,
                   help="the cell config to write into (make one with "
                        "`cellctl config default > cell.toml`)")
    a.add_argument("--password-stdin", action="store_true",
                   help="read the password as one line from stdin (no prompt)")
    a.set_defaults(func=add_user)


def _password(args) -> str:
    if args.password_stdin:
        line = sys.stdin.readline()
        return line.rstrip("\r\n")
    if not sys.stdin.isatty():
        raise ConfigError("no terminal to ask the password on: give it with --password-stdin",
                          key="--password-stdin")
    first = getpass.getpass(f"password for {args.name}: ")
    if getpass.getpass("again: ") != first:
        raise ConfigError("the two passwords differ; nothing written")
    return first


def with_user(text: str, name: str, role: str, hashed: str) -> str:
    """``text`` (a TOML config) with the ``[hmi.users.NAME]`` table set to role/hash."""
    block = [f"[hmi.users.{name}]", f'role = "{role}"', f'password = "{hashed}"']
    lines = text.splitlines()
    header = re.compile(r"^\s*\[\s*hmi\s*\.\s*users\s*\.\s*" + re.escape(name) + r"\s*\]\s*$")
    start = next((i for i, ln in enumerate(lines) if header.match(ln)), None)
    if start is None:
        while lines and not lines[-1].strip():
            lines.pop()
        return "\n".join(lines + [""] + block) + "\n"
    end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")),
               len(lines))
    return "\n".join(lines[:start] + block + lines[end:]) + "\n"


def add_user(args) -> int:
    from controller.config import parse_config
    from controller.hmi.auth import hash_password
    if not NAME_RE.match(args.name):
        raise ConfigError(f"a user name is 1-64 letters, digits, _ or -, got {args.name!r}",
                          key="name")
    path = Path(args.config)
    try:
        text = path.read_text("utf-8")
    except FileNotFoundError:
        raise ConfigError("config file not found (make one with `cellctl config default > "
                          f"{path}`)", path=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read config file: {exc}", path=str(path)) from None
    parse_config(text, label=str(path), base_dir=path.resolve().parent)   # loads as it is
    new = with_user(text, args.name, args.role, hash_password(_password(args)))
    parse_config(new, label=str(path), base_dir=path.resolve().parent)    # and after
    fd, tmp = tempfile.mkstemp(dir=str(path.resolve().parent), prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(new)
        try:
            os.chmod(tmp, path.stat().st_mode & 0o777)
        except OSError:
            pass
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    write_out(f"user {args.name} ({args.role}) written to {path} (a salted scrypt hash; "
              "the password itself is stored nowhere)\n")
    return 0
