"""Who may act on the operator screen: users, password hashes, sessions, login limits.

Passwords are stored only as salted scrypt hashes (:mod:`controller.passwords`) in the
config's ``[hmi.users.NAME]`` tables, written by ``cellctl hmi add-user``.

A login gives a session: a random token in an HttpOnly, SameSite=Strict cookie and a
random CSRF token the page sends back in the ``X-CSRF-Token`` header of every POST.
Failed logins are limited per user name and per client address
(:class:`LoginLimiter`).  Roles: ``operator`` (stop, reset, hold, acknowledge) and
``engineer`` (also calibration verify, recipe and product select);
:data:`controller.cell.commands.RULES` says which command needs which.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass

from cellctl.errors import ConfigError
from controller.passwords import hash_password, parse_hash, verify_password  # noqa: F401


@dataclass
class Session:
    user: str
    role: str
    csrf: str
    expires: float


class Sessions:
    """Logged-in sessions by token (in memory: a restart logs everyone out)."""

    def __init__(self, minutes: float = 480.0):
        self.ttl_s = float(minutes) * 60.0
        self._by_token: dict[str, Session] = {}
        self._lock = threading.Lock()

    def create(self, user: str, role: str) -> tuple[str, Session]:
        token = secrets.token_urlsafe(32)
        s = Session(user, role, secrets.token_urlsafe(24), time.time() + self.ttl_s)
        with self._lock:
            now = time.time()
            for t in [t for t, v in self._by_token.items() if v.expires < now]:
                del self._by_token[t]
            self._by_token[token] = s
        return token, s

    def get(self, token: str | None) -> Session | None:
        if not token:
            return None
        with self._lock:
            s = self._by_token.get(token)
            if s is None:
                return None
            if s.expires < time.time():
                del self._by_token[token]
                return None
            return s

    def drop(self, token: str | None) -> None:
        with self._lock:
            self._by_token.pop(token or "", None)


class LoginLimiter:
    """At most ``attempts`` failed logins per ``window_s`` for one user name and for one
    client address; past that every login (even a right one) is refused until the
    oldest failure leaves the window."""

    def __init__(self, attempts: int = 5, window_s: float = 60.0):
        self.attempts, self.window_s = int(attempts), float(window_s)
        self._fails: dict[str, deque] = {}
        self._lock = threading.Lock()

    def _keys(self, user: str, client: str) -> tuple[str, str]:
        return f"user:{user.lower()}", f"addr:{client}"

    def retry_after(self, user: str, client: str) -> float:
        """Seconds until a login of ``user`` from ``client`` may be tried (0: now)."""
        now = time.monotonic()
        wait = 0.0
        with self._lock:
            for k in self._keys(user, client):
                q = self._fails.get(k)
                while q and now - q[0] > self.window_s:
                    q.popleft()
                if q and len(q) >= self.attempts:
                    wait = max(wait, self.window_s - (now - q[0]))
        return wait

    def failed(self, user: str, client: str) -> None:
        now = time.monotonic()
        with self._lock:
            for k in self._keys(user, client):
                q = self._fails.setdefault(k, deque(maxlen=self.attempts * 4))
                q.append(now)
            if len(self._fails) > 10000:         # bounded: forget the oldest keys
                for k in list(self._fails)[:5000]:
                    del self._fails[k]

    def succeeded(self, user: str, client: str) -> None:
        with self._lock:
            self._fails.pop(self._keys(user, client)[0], None)


class Users:
    """The ``[hmi.users]`` tables: ``{name: {"role", "password"}}`` (hashes checked)."""

    def __init__(self, users: dict):
        from controller.cell.commands import ROLES
        self.users = {}
        for name, u in (users or {}).items():
            role = u.get("role")
            if role not in ROLES:
                raise ConfigError(f"role must be one of {', '.join(ROLES)}, got {role!r}",
                                  key=f"hmi.users.{name}.role")
            try:
                parse_hash(u.get("password", ""))
            except ConfigError as exc:
                raise ConfigError(str(exc), key=f"hmi.users.{name}.password") from None
            self.users[name] = {"role": role, "password": u["password"]}
        # a login for an unknown name costs as much as one for a known name
        self._dummy = hash_password(secrets.token_urlsafe(12))

    def check(self, name: str, password: str) -> str | None:
        """The user's role when ``password`` is right, else None."""
        u = self.users.get(name)
        ok = verify_password(password, u["password"] if u else self._dummy)
        return u["role"] if (u and ok) else None
