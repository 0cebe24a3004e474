"""Who may do what on the OPC UA server, and the server's certificate.

* Users: ``[opcua.users.NAME] password_hash = "scrypt$N$r$p$salt$hash"`` (salted scrypt,
  RFC 7914, :func:`hashlib.scrypt`; the format of the operator screen's users, issue 12),
  made by ``cellctl opcua hash-password``.  :class:`CellUsers` is asyncua's user
  manager: an anonymous session is let in only when ``opcua.anonymous`` allows it, a
  user name only with its password; five failed logins of one name within a minute
  lock that name for a minute (a guessing client gets no scrypt time).
* :class:`CellPermissions` is asyncua's permission ruleset, checked on every request:
  every session may read, browse and subscribe; nobody may write or change the address
  space; a method call (Stop, Reset) only an authenticated user, and only when
  ``opcua.commands`` is on.  The user of a call is kept in :data:`CALLER` for the
  method (the same request's task).
* :class:`TrustedClients` is the trust list of client application certificates.
* :func:`make_certificate` writes the self-signed application instance certificate
  (OPC 10000-6 6.2.2) with the server's application URI, :func:`certificate_problem`
  says what is wrong with one before the server starts.
"""

from __future__ import annotations

import contextvars
import ipaddress
import logging
import socket
import threading
import time
from collections import deque
from pathlib import Path

from cellctl.errors import ConfigError
from controller.passwords import hash_password, parse_hash, verify_password  # noqa: F401

log = logging.getLogger(__name__)

LOCK_FAILURES, LOCK_WINDOW_S = 5, 60.0

#: the authenticated user of the method call being served ("" anonymous)
CALLER: contextvars.ContextVar[str] = contextvars.ContextVar("opcua_caller", default="")


def check_hash(stored: str) -> str | None:
    """The config schema's check of ``opcua.users.NAME.password_hash``."""
    try:
        parse_hash(stored, "cellctl opcua hash-password")
    except ConfigError as exc:
        return exc.message
    return None


# -- asyncua's user manager and permission ruleset ------------------------------------------------
class CellUsers:
    """asyncua user manager: ``get_user`` returns a User or None (BadUserAccessDenied)."""

    def __init__(self, users: dict[str, str], anonymous: bool, clock=time.monotonic):
        self.users, self.anonymous, self.clock = dict(users), bool(anonymous), clock
        self._fails: dict[str, deque] = {}
        self._lock = threading.Lock()

    def get_user(self, iserver, username=None, password=None, certificate=None):
        from asyncua.crypto.permission_rules import User, UserRole
        if username is None:     # anonymous: the server offers no X509 identity token
            if self.anonymous:
                return User(role=UserRole.Anonymous)
            log.warning("OPC UA: anonymous session refused (opcua.anonymous = false)")
            return None
        name = str(username)
        if self._locked(name):
            log.warning("OPC UA: login of %r refused: locked after %d failures", name,
                        LOCK_FAILURES)
            return None
        stored = self.users.get(name)
        ok = stored is not None and password is not None and verify_password(str(password),
                                                                               stored)
        if not ok:
            self._failed(name)
            log.warning("OPC UA: login of %r refused (unknown user or wrong password)", name)
            return None
        log.info("OPC UA: user %r logged in", name)
        return User(role=UserRole.User, name=name)

    def _locked(self, name: str) -> bool:
        with self._lock:
            q = self._fails.get(name)
            now = self.clock()
            while q and now - q[0] > LOCK_WINDOW_S:
                q.popleft()
            return bool(q) and len(q) >= LOCK_FAILURES

    def _failed(self, name: str) -> None:
        with self._lock:
            self._fails.setdefault(name, deque()).append(self.clock())


def _request_ids(*names: str) -> set:
    from asyncua import ua
    return {ua.NodeId(getattr(ua.ObjectIds, f"{n}Request_Encoding_DefaultBinary")) for n in names}


class CellPermissions:
    """asyncua permission ruleset: read for every session, calls for users, no writes."""

    def __init__(self, commands: bool):
        self.commands = bool(commands)
        self._read = _request_ids(
            "CreateSession", "CloseSession", "ActivateSession", "Read", "Browse", "BrowseNext",
            "GetEndpoints", "FindServers", "TranslateBrowsePathsToNodeIds",
            "CreateSubscription", "ModifySubscription", "DeleteSubscriptions",
            "TransferSubscriptions", "CreateMonitoredItems", "ModifyMonitoredItems",
            "DeleteMonitoredItems", "SetMonitoringMode", "SetPublishingMode", "Publish",
            "Republish", "RegisterNodes", "UnregisterNodes", "CloseSecureChannel")
        self._call = next(iter(_request_ids("Call")))

    def check_validity(self, user, action_type_id, body) -> bool:
        from asyncua.crypto.permission_rules import UserRole
        if action_type_id in self._read:
            return True
        if action_type_id == self._call and self.commands and user is not None \
                and user.role == UserRole.User:
            CALLER.set(user.name or "")
            return True
        if action_type_id == self._call:
            log.warning("OPC UA: a method call by %s refused", _who(user))
        return False


def _who(user) -> str:
    if user is None or getattr(user, "name", None) is None:
        return "an anonymous session"
    return f"user {user.name!r}"


# -- the server's certificate ------------------------------------------------------------------
def make_certificate(cert_path: Path, key_path: Path, *, application_uri: str,
                     common_name: str, hosts: list[str], days: int = 730,
                     force: bool = False) -> str:
    """Write a self-signed application instance certificate (DER) and its RSA-2048 key
    (PEM, owner-only); returns the certificate's SHA-1 thumbprint (what a client shows
    when asked to trust it).  ``hosts``: names and IP addresses the clients use."""
    from asyncua.crypto.cert_gen import (dump_private_key_as_pem, generate_private_key,
                                         generate_self_signed_app_certificate)
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID
    for p in (cert_path, key_path):
        if p.exists() and not force:
            raise ConfigError(f"{p} exists; --force replaces it (clients that trust the old "
                              "certificate must then trust the new one)")
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(application_uri)]
    for h in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    key = generate_private_key()
    cert = generate_self_signed_app_certificate(
        key, common_name, {"organizationName": "cellctl"}, names,
        extended=[ExtendedKeyUsageOID.SERVER_AUTH], days=int(days))
    cert_path.parent.mkdir(parents=True, exist_ok=True)
    key_path.parent.mkdir(parents=True, exist_ok=True)
    key_path.touch(mode=0o600, exist_ok=True)
    key_path.chmod(0o600)
    key_path.write_bytes(dump_private_key_as_pem(key))
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.DER))
    return cert.fingerprint(hashes.SHA1()).hex(":")


def default_hosts(bind_host: str) -> list[str]:
    """The names a certificate should carry: this machine's name, localhost, and the
    bind address when it is one (not the wildcard)."""
    out = [socket.gethostname(), "localhost", "127.0.0.1"]
    try:
        ip = ipaddress.ip_address(bind_host)
        if not ip.is_unspecified:
            out.append(bind_host)
    except ValueError:
        out.append(bind_host)
    return out


def certificate_problem(cert_path: Path, key_path: Path, application_uri: str) -> str | None:
    """Why the certificate cannot serve (unreadable, expired, another application URI,
    a key that is not its own), or None."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    try:
        cert = x509.load_der_x509_certificate(cert_path.read_bytes())
    except (OSError, ValueError) as exc:
        return f"certificate {cert_path} cannot be read as DER ({exc})"
    try:
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        return f"private key {key_path} cannot be read as PEM ({exc})"
    if key.public_key().public_numbers() != cert.public_key().public_numbers():
        return f"private key {key_path} does not belong to certificate {cert_path}"
    now = time.time()
    if cert.not_valid_after_utc.timestamp() < now:
        return f"certificate {cert_path} expired on {cert.not_valid_after_utc:%Y-%m-%d}"
    try:
        uris = cert.extensions.get_extension_for_class(
            x509.SubjectAlternativeName).value.get_values_for_type(x509.UniformResourceIdentifier)
    except x509.ExtensionNotFound:
        uris = []
    if application_uri not in uris:
        return (f"certificate {cert_path} was made for {', '.join(uris) or 'no application URI'}"
                f", the server's application URI is {application_uri}: run `cellctl opcua "
                "make-cert --force`")
    return None


# -- client application certificates ------------------------------------------------------------
class TrustedClients:
    """asyncua certificate validator: the trust list of client application certificates.

    A client that opens a session on the Sign&Encrypt endpoint is accepted only when its
    certificate (DER or PEM, any file name) is in ``folder/trusted``, read again at each
    new session (trusting a client needs no restart); an unknown or expired one is
    refused (BadCertificateUntrusted / BadCertificateTimeInvalid) and an unknown one is
    written to ``folder/rejected/<SHA-1 thumbprint>.der``, the usual OPC UA workflow: the
    integrator moves it to ``trusted/``.  Sessions without security present no
    certificate and are not checked here (they exist only on loopback).
    """

    def __init__(self, folder: Path):
        self.trusted, self.rejected = Path(folder) / "trusted", Path(folder) / "rejected"

    def fingerprints(self) -> set[bytes]:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes
        out = set()
        for p in sorted(self.trusted.glob("*")) if self.trusted.is_dir() else []:
            try:
                data = p.read_bytes()
                cert = x509.load_pem_x509_certificate(data) if data.lstrip().startswith(
                    b"-----BEGIN") else x509.load_der_x509_certificate(data)
            except (OSError, ValueError) as exc:
                log.warning("OPC UA: %s in the trusted clients is no certificate (%s)", p, exc)
                continue
            out.add(cert.fingerprint(hashes.SHA256()))
        return out

    async def __call__(self, cert, app_description) -> None:
        from asyncua import ua
        from asyncua.common.utils import ServiceError
        from cryptography.hazmat.primitives import hashes
        thumb = cert.fingerprint(hashes.SHA1()).hex()
        app = getattr(app_description, "ApplicationUri", None) or "?"
        now = time.time()
        if not (cert.not_valid_before_utc.timestamp() <= now
                <= cert.not_valid_after_utc.timestamp()):
            log.warning("OPC UA: client %s refused: its certificate %s is not valid now", app,
                        thumb)
            raise ServiceError(ua.StatusCodes.BadCertificateTimeInvalid)
        if cert.fingerprint(hashes.SHA256()) in self.fingerprints():
            return
        from cryptography.hazmat.primitives import serialization
        try:
            self.rejected.mkdir(parents=True, exist_ok=True)
            path = self.rejected / f"{thumb}.der"
            path.write_bytes(cert.public_bytes(serialization.Encoding.DER))
        except OSError as exc:
            path = f"(not saved: {exc})"
        log.warning("OPC UA: client %s refused: certificate %s is not trusted; to trust it, "
                    "move %s to %s", app, thumb, path, self.trusted)
        raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)
