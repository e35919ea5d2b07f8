"""MAVLink 2 signing key handling, shared by the mock and the ground station.

Deliberately tiny (stdlib only) so ``gcs`` can import it without pulling in the mock.
The key file holds a passphrase on its first line; the 32-byte secret key is the SHA-256 of
the passphrase (UTF-8, surrounding whitespace stripped), as MAVProxy's ``signing setup`` does.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

#: MAVLink signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S = 1420070400

#: Message ids accepted unsigned when signing is on (HEARTBEAT, RADIO_STATUS).
UNSIGNED_OK_MSGIDS = frozenset({0, 109})


class SigningKeyError(ValueError):
    """The signing key file is missing, unreadable or empty."""


def key_from_passphrase(passphrase: str) -> bytes:
    """32-byte secret key = SHA-256(passphrase) (MAVProxy convention)."""
    phrase = passphrase.strip()
    if not phrase:
        raise SigningKeyError("signing passphrase is empty")
    return hashlib.sha256(phrase.encode("utf-8")).digest()


def load_signing_key(path: str | Path) -> bytes:
    """Read the passphrase file at ``path`` (first line) and return the 32-byte secret key."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"{p}: cannot read signing key file: {exc}") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise SigningKeyError(f"{p}: signing key file is empty (want a passphrase on line 1)")
    return key_from_passphrase(lines[0])


def signing_timestamp_now() -> int:
    """Current MAVLink signing timestamp (10 us units since 2015-01-01, wall clock)."""
    return int(max(time.time() - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


def allow_unsigned(_mav: object, msg_id: int) -> bool:
    """pymavlink ``allow_unsigned_callback``: only HEARTBEAT and RADIO_STATUS pass unsigned."""
    return msg_id in UNSIGNED_OK_MSGIDS
