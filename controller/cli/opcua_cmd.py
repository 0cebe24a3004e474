"""``cellctl opcua``: the OPC UA server's certificate, its users' password hashes, its nodes.

    cellctl opcua make-cert [--config C] [--url URL] [--host NAME]... [--days N] [--force]
    cellctl opcua hash-password [--stdin]
    cellctl opcua nodes

The server itself runs inside ``cellctl run --opcua opc.tcp://HOST:PORT`` (docs/OPCUA.md).
"""

from __future__ import annotations

import getpass
import sys

from cellctl.errors import ConfigError
from controller.cli.common import add_config_option, write_out


def register(sub) -> None:
    p = sub.add_parser("opcua", help="the OPC UA server: certificate, user passwords, nodes")
    s = p.add_subparsers(dest="opcua_command", metavar="ACTION", required=True)
    c = s.add_parser("make-cert", help="write the server's self-signed certificate and key",
                     description="Write the OPC UA server's application instance certificate "
                                 "(self-signed, RSA 2048, SHA-256, with the server's "
                                 "application URI) and its private key to the config's "
                                 "opcua.certificate and opcua.private_key, and print its SHA-1 "
                                 "thumbprint (what a client shows when it is asked to trust "
                                 "the server).")
    add_config_option(c)
    c.add_argument("--url", default=None, help="the server's opc.tcp:// URL (default: "
                                               "opcua.url); its host goes into the certificate")
    c.add_argument("--host", action="append", default=[], metavar="NAME",
                   help="a further host name or IP address clients use (repeatable)")
    c.add_argument("--days", type=int, default=730, help="validity in days (default 730)")
    c.add_argument("--force", action="store_true", help="replace existing files")
    c.set_defaults(func=_make_cert)
    h = s.add_parser("hash-password", help="print the password_hash line of an "
                                           "[opcua.users.NAME] table",
                     description="Ask for a password (twice; --stdin: one line from standard "
                                 "input) and print `password_hash = \"scrypt$...\"` to paste "
                                 "into [opcua.users.NAME] of the cell's config.")
    h.add_argument("--stdin", action="store_true", help="read the password from stdin")
    h.set_defaults(func=_hash_password)
    n = s.add_parser("nodes", help="print the node table of docs/OPCUA.md (every node below "
                                   "Objects/PackMLObjects/Cell, its type and meaning)")
    n.set_defaults(func=_nodes)


def _make_cert(args) -> int:
    from controller.config import load_config, resolve_path
    from controller.opcua.security import default_hosts, make_certificate
    from controller.opcua.settings import default_application_uri, parse_url
    cfg = load_config(args.config)
    o = cfg["opcua"]
    url = args.url or o["url"] or "opc.tcp://127.0.0.1:4840"
    host, _ = parse_url(url, key="--url" if args.url else "opcua.url")
    if not 1 <= args.days <= 36500:
        raise ConfigError(f"must be 1 to 36500, got {args.days}", key="--days")
    uri = o["application_uri"] or default_application_uri(cfg)
    cert, key = resolve_path(cfg, o["certificate"]), resolve_path(cfg, o["private_key"])
    thumb = make_certificate(cert, key, application_uri=uri,
                             common_name=f"cellctl {cfg['cell']['name']}",
                             hosts=default_hosts(host) + list(args.host), days=args.days,
                             force=args.force)
    write_out(f"certificate {cert}\nprivate key {key} (owner read/write only)\n"
              f"application URI {uri}\nSHA-1 thumbprint {thumb}\n")
    return 0


def _hash_password(args) -> int:
    from controller.opcua.security import hash_password
    if args.stdin:
        pw = sys.stdin.readline().rstrip("\r\n")
    else:
        pw = getpass.getpass("password: ")
        if getpass.getpass("again: ") != pw:
            raise ConfigError("the two passwords differ")
    write_out(f'password_hash = "{hash_password(pw)}"\n')
    return 0


def node_table() -> str:
    """The markdown table of every node a server with Stop and Reset builds (what
    docs/OPCUA.md shows between its ``nodes`` markers)."""
    import asyncio

    from controller.opcua import space

    async def build():
        from asyncua import Server
        srv = Server()
        await srv.init()
        sp = await space.build(srv, cell_name="cell", alarm_history=100,
                               commands={"Stop": _none, "Reset": _none})
        return space.markdown_table(sp.docs)
    return asyncio.run(build())


async def _none(parent):
    return []


def _nodes(args) -> int:
    write_out(node_table())
    return 0
