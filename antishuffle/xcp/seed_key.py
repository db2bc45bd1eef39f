"""Seed & key of the XCP slave: the algorithm (public) and the secret (a key file, never in
the repository).

The algorithm, for a tool vendor's seed-and-key function::

    key = HMAC-SHA256(secret, bytes([resource]) + seed)[:len(seed)]

``resource`` is the XCP resource bit being unlocked (CAL/PAG 0x01, DAQ 0x04), ``seed`` the
bytes GET_SEED returned, ``secret`` the bytes of the key file (64 hex digits, i.e. 32
bytes; ``scripts/gen-xcp-key FILE`` makes one).  The seed is fresh random bytes for every
GET_SEED and as long as one response carries (``MAX_CTO - 2``, at most 16: 6 bytes on CAN,
16 on Ethernet), so the key goes back in one UNLOCK; longer seeds and keys in several
parts work too.  A wrong key locks the resource and drops the connection (the XCP rule),
so guessing costs a CONNECT per try.

Seed & key is access control between a calibration tool and an ECU on a bench, not
encryption: anyone on the transport can read the traffic.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from pathlib import Path

MAX_SEED_BYTES = 16
SECRET_BYTES = 32


class KeyFileError(ValueError):
    """The key file is missing, malformed or readable by others; the message names the fix."""


def compute_key(secret: bytes, resource: int, seed: bytes) -> bytes:
    """The key that unlocks ``resource`` for ``seed`` (module docstring)."""
    return hmac.new(secret, bytes([resource & 0xFF]) + bytes(seed), hashlib.sha256).digest()[:len(seed)]


def new_seed(length: int) -> bytes:
    return secrets.token_bytes(max(1, min(length, MAX_SEED_BYTES)))


def keys_match(expected: bytes, received: bytes) -> bool:
    return hmac.compare_digest(expected, received)


def load_secret(path: Path) -> bytes:
    """The secret of ``path`` (hex digits, whitespace ignored); refuses a file that group or
    others can read, like ssh does, since whoever reads it can calibrate the ECU."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise KeyFileError(f"{path}: no such key file (make one with scripts/gen-xcp-key {path})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"{path}: cannot read the key file: {exc}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{path}: readable by group or others; run chmod 600 {path}")
    try:
        secret = bytes.fromhex("".join(text.split()))
    except ValueError:
        raise KeyFileError(f"{path}: not hex digits (make a new one with scripts/gen-xcp-key)") from None
    if len(secret) < 16:
        raise KeyFileError(f"{path}: {len(secret)} bytes; the secret needs at least 16 (scripts/gen-xcp-key)")
    return secret


def write_secret(path: Path) -> None:
    """Write a new random secret to ``path`` (mode 600); refuses to overwrite."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as handle:
        handle.write(secrets.token_hex(SECRET_BYTES) + "\n")


__all__ = ["KeyFileError", "MAX_SEED_BYTES", "compute_key", "keys_match", "load_secret", "new_seed", "write_secret"]
