"""MAVLink 2 signing keys from files.

A key file holds the 32-byte secret either as 32 raw bytes or as 64 hexadecimal characters
(a trailing newline is allowed). MAVProxy's ``signing setup PASSPHRASE`` and QGroundControl use
``SHA-256(passphrase)`` as the secret, so a key shared with them is written as::

    printf %s 'PASSPHRASE' | sha256sum | cut -c1-64 > key && chmod 600 key

The file must be a regular file that only its owner can read or write (mode 0600, or 0400):
a key others can read is no secret, so anything else is refused.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from bridge.errors import SigningError

__all__ = ["KEY_BYTES", "load_signing_key"]

KEY_BYTES = 32
"""Length of a MAVLink 2 signing secret."""

_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte secret stored in ``path``.

    Raises:
        SigningError: naming the file when it is missing, a symbolic link, not a regular
            file, of a mode other than 0600 (or 0400), or not 32 raw bytes / 64 hex characters.
    """
    path = Path(path)
    try:
        # O_NOFOLLOW: the mode we check must be the mode of the file we read.
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError as err:
        raise SigningError(f"{path}: cannot open the signing key: {err.strerror}") from err
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise SigningError(f"{path}: the signing key is not a regular file")
        mode = stat.S_IMODE(info.st_mode)
        if mode not in (0o600, 0o400):
            raise SigningError(
                f"{path}: the signing key has mode {mode:04o}; it must be 0600 "
                f"(chmod 600 {path}) so that only its owner can read it"
            )
        data = os.read(fd, 4 * KEY_BYTES + 1)
    finally:
        os.close(fd)
    if len(data) == KEY_BYTES:
        return data
    text = data.rstrip(b"\r\n")
    if len(text) == 2 * KEY_BYTES and all(chr(c) in _HEX_DIGITS for c in text):
        return bytes.fromhex(text.decode("ascii"))
    raise SigningError(
        f"{path}: a signing key is {KEY_BYTES} raw bytes or {2 * KEY_BYTES} hex characters, "
        f"got {len(data)} bytes"
    )
