"""Password hashes for the cell's users (the operator screen's and the OPC UA server's).

Passwords are stored only as salted scrypt hashes (:func:`hashlib.scrypt`, RFC 7914:
memory-hard, so a stolen config does not give the passwords away cheaply)::

    scrypt$16384$8$1$<salt, base64>$<hash, base64>

``cellctl hmi add-user`` and ``cellctl opcua hash-password`` write them; one format for
both, so one engineer's hash may serve on both.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets

from cellctl.errors import ConfigError

SCRYPT_N, SCRYPT_R, SCRYPT_P = 2 ** 14, 8, 1
SALT_BYTES, KEY_BYTES = 16, 32
MIN_PASSWORD = 8
#: scrypt's memory limit for a verify (N=2**14, r=8 needs 16 MiB; a hash asking for more
#: than this is refused by hashlib, not allowed to exhaust the line PC)
MAX_MEM = 256 * 1024 * 1024


def hash_password(password: str, *, n: int = SCRYPT_N, r: int = SCRYPT_R,
                  p: int = SCRYPT_P) -> str:
    """The stored form of ``password``: ``scrypt$N$r$p$salt$hash`` (fresh random salt)."""
    if len(password) < MIN_PASSWORD:
        raise ConfigError(f"a password needs at least {MIN_PASSWORD} characters")
    salt = secrets.token_bytes(SALT_BYTES)
    key = hashlib.scrypt(password.encode("utf-8"), salt=salt, n=n, r=r, p=p, dklen=KEY_BYTES)
    b64 = lambda b: base64.b64encode(b).decode("ascii")  # noqa: E731
    return f"scrypt${n}${r}${p}${b64(salt)}${b64(key)}"


def parse_hash(stored: str, maker: str = "cellctl hmi add-user") -> tuple[int, int, int,
                                                                          bytes, bytes]:
    """``(n, r, p, salt, key)`` of a stored hash; ConfigError naming ``maker`` (the
    command that writes one) when it is not one."""
    parts = stored.split("$") if isinstance(stored, str) else []
    try:
        if len(parts) != 6 or parts[0] != "scrypt":
            raise ValueError
        n, r, p = int(parts[1]), int(parts[2]), int(parts[3])
        salt = base64.b64decode(parts[4], validate=True)
        key = base64.b64decode(parts[5], validate=True)
        if n < 2 or n & (n - 1) or not 1 <= r <= 64 or not 1 <= p <= 16 or not salt \
                or len(key) < 16:
            raise ValueError
    except ValueError:
        raise ConfigError(f"not a password hash of `{maker}` (scrypt$N$r$p$salt$hash)") from None
    return n, r, p, salt, key


def verify_password(password: str, stored: str) -> bool:
    """True when ``password`` matches ``stored`` (compared in constant time)."""
    n, r, p, salt, key = parse_hash(stored)
    got = hashlib.scrypt(password.encode("utf-8"), salt=salt, n=n, r=r, p=p,
                         dklen=len(key), maxmem=MAX_MEM)
    return hmac.compare_digest(got, key)
