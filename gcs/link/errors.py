"""The link's one exception type, and MAVLink 2 signing-key loading and diagnosis."""

from __future__ import annotations

from pathlib import Path

from mavcommon import signing

SIGNING_ERROR_NO_KEY = "vehicle rejects unsigned commands: check --signing-key"
SIGNING_ERROR_BAD_KEY = "vehicle frames fail our signature check: check --signing-key"


class LinkError(RuntimeError):
    """A link-level failure with a one-line operator-readable reason."""


class LockstepMismatch(LinkError):
    """The station and the vehicle disagree on lockstep (asked for and not advertised, or
    advertised and not asked for): found at connect, before anything is armed."""


def load_signing_key(path: str | Path) -> bytes:
    """MAVLink 2 secret key (32 bytes) = SHA-256 of the one-line passphrase in ``path``
    (:mod:`mavcommon.signing`, the one derivation both sides use); LinkError on a bad file."""
    try:
        return signing.load_signing_key(path)
    except signing.SigningKeyError as exc:
        raise LinkError(str(exc)) from None
