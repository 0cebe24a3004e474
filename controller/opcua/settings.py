"""The ``[opcua]`` section (or ``cellctl run --opcua URL``) as one checked object.

The security rule lives here, before anything starts: on a loopback address the server
may offer anonymous read-only access without encryption; bound to any other address
(``0.0.0.0`` included) it offers only Basic256Sha256 Sign&Encrypt and refuses to start
without its certificate and private key (``cellctl opcua make-cert`` writes them).  No
asyncua import here: ``cellctl config check`` and the CLI's refusals stay fast.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from cellctl.errors import ConfigError

DEFAULT_PORT = 4840
SCHEME = "opc.tcp"


def parse_url(url: str, *, key: str = "opcua.url") -> tuple[str, int]:
    """``(host, port)`` of ``opc.tcp://HOST[:PORT]``; ConfigError naming ``key`` otherwise."""
    try:
        u = urlsplit(url)
        port = u.port
    except ValueError as exc:
        raise ConfigError(f"{url!r} is not an opc.tcp://HOST:PORT URL ({exc})", key=key) from None
    if u.scheme != SCHEME or not u.hostname:
        raise ConfigError(f"{url!r} is not an opc.tcp://HOST:PORT URL "
                          "(e.g. opc.tcp://127.0.0.1:4840)", key=key)
    if u.path not in ("", "/") or u.query or u.fragment or u.username or u.password:
        raise ConfigError(f"{url!r}: only opc.tcp://HOST:PORT is used (no path, query or "
                          "user)", key=key)
    if port == 0:
        raise ConfigError(f"{url!r}: port must be 1 to 65535", key=key)
    return u.hostname, port or DEFAULT_PORT


def check_url(url: str) -> str | None:
    """The config schema's check of ``opcua.url`` (``""``: no server)."""
    if url == "":
        return None
    try:
        parse_url(url)
    except ConfigError as exc:
        return exc.message
    return None


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class OpcuaSettings:
    """What the server needs, resolved from the config (paths absolute)."""

    url: str
    host: str
    port: int
    application_uri: str
    certificate: Path
    private_key: Path
    anonymous: bool
    commands: bool
    users: dict[str, str] = field(default_factory=dict)     # name -> scrypt hash
    client_certificates: Path | None = None   # trusted/ and rejected/ client certificates
    alarm_history: int = 100
    cell_name: str = "cell"
    log_db: Path | None = None

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    @property
    def has_certificate(self) -> bool:
        return self.certificate.is_file() and self.private_key.is_file()

    @property
    def secure_only(self) -> bool:
        """Off loopback: Basic256Sha256 Sign&Encrypt is the only endpoint."""
        return not self.loopback

    def describe(self) -> str:
        """One line for the terminal: where it listens and who may do what."""
        who = []
        if self.anonymous:
            who.append("anonymous read-only")
        if self.users:
            who.append(f"{len(self.users)} user(s)" + (" may Stop / Reset" if self.commands
                                                      else ", read-only"))
        sec = "Basic256Sha256 Sign&Encrypt only" if self.secure_only else (
            "no security (loopback)" + (" and Basic256Sha256 Sign&Encrypt"
                                        if self.has_certificate else ""))
        return f"OPC UA server {self.url}: {sec}; {', '.join(who) or 'nobody may log in'}"


def default_application_uri(cfg: dict) -> str:
    return f"urn:cellctl:{cfg['cell']['name']}"


def settings_from_config(cfg: dict, url: str | None = None) -> OpcuaSettings | None:
    """The server's settings, or None when neither ``url`` (``--opcua``) nor
    ``opcua.url`` asks for one.  Refuses (ConfigError, one line) a server that may not
    start: off loopback without its certificate, commands without a user, no way to
    log in at all."""
    from controller.config import resolve_path
    o = cfg["opcua"]
    key = "--opcua" if url else "opcua.url"
    url = url if url else o["url"]
    if not url:
        return None
    host, port = parse_url(url, key=key)
    s = OpcuaSettings(
        url=url, host=host, port=port,
        application_uri=o["application_uri"] or default_application_uri(cfg),
        certificate=resolve_path(cfg, o["certificate"]),
        private_key=resolve_path(cfg, o["private_key"]),
        anonymous=bool(o["anonymous"]), commands=bool(o["commands"]),
        users={name: u["password_hash"] for name, u in o["users"].items()},
        client_certificates=resolve_path(cfg, o["client_certificates"]),
        alarm_history=int(o["alarm_history"]), cell_name=cfg["cell"]["name"],
        log_db=resolve_path(cfg, cfg["cell"]["log_db"]))
    if s.secure_only and not s.has_certificate:
        missing = [str(p) for p in (s.certificate, s.private_key) if not p.is_file()]
        raise ConfigError(
            f"{url} is not a loopback address: the OPC UA server then offers only "
            f"Basic256Sha256 Sign&Encrypt and needs its certificate and key, missing: "
            f"{', '.join(missing)}; create them with `cellctl opcua make-cert` (or bind "
            "opc.tcp://127.0.0.1:PORT)", key=key)
    if s.commands and not s.users:
        raise ConfigError("opcua.commands = true needs at least one [opcua.users.NAME] "
                          "(Stop and Reset are never offered to anonymous sessions)",
                          key="opcua.commands")
    if not s.anonymous and not s.users:
        raise ConfigError("opcua.anonymous = false and no [opcua.users.NAME]: nobody could "
                          "log in", key="opcua.anonymous")
    return s
