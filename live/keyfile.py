"""Key files: the station's and the server's long-term 32-byte key, one grammar in Python and in C.

A key file is 64 hex digits and at most one line end (``\\n`` or ``\\r\\n``), nothing else, readable by its
owner only; the station's reader (``dt_proto_parse_key``) takes exactly the same files, held equal by the tests.
The long-term key never authenticates a datagram itself: the handshake derives every key from it
(:mod:`live.handshake`).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

__all__ = ["KeyFileError", "new_key", "write_key", "read_key", "parse_key", "KEY_BYTES"]

KEY_BYTES = 32
_GRAMMAR = re.compile(rb"[0-9a-fA-F]{64}(?:\n|\r\n)?")


class KeyFileError(ValueError):
    """A key file that cannot be used (missing, readable by others, or not a 32-byte key)."""


def new_key() -> bytes:
    """A fresh 32-byte key from the operating system's random source."""
    return os.urandom(KEY_BYTES)


def parse_key(text: bytes) -> bytes | None:
    """The key in a key file's bytes, or None when they are not 64 hex digits and at most a line end."""
    return bytes.fromhex(text[:64].decode("ascii")) if _GRAMMAR.fullmatch(text) else None


def write_key(path: str | os.PathLike, key: bytes | None = None, *, force: bool = False) -> Path:
    """Write a key file (64 hex digits and a newline), readable by its owner only (mode 0600)."""
    path = Path(path)
    key = new_key() if key is None else key
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
        raise ValueError(f"a key is {KEY_BYTES} bytes")
    flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path} exists; use --force to replace the key") from None
    except OSError as e:  # ELOOP: a symbolic link in the key's place is never followed, even with --force
        raise KeyFileError(f"cannot write the key file {path}: {e.strerror} (a link is never followed)") from None
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(key.hex() + "\n")
    return path


def read_key(path: str | os.PathLike) -> bytes:
    """The key in a key file; refused when it is not a regular file, when group or others may read it, or when it is
    not 64 hex digits and at most a line end.  Opened without blocking (a FIFO in its place is refused)."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as e:
        raise KeyFileError(f"cannot read the key file {path}: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"the key file {path} is not a regular file (a directory, a FIFO or a device)")
        if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise KeyFileError(f"the key file {path} is accessible to group or others (mode "
                               f"{stat.S_IMODE(st.st_mode):04o}); chmod 600 it")
        text = os.read(fd, 68)
    finally:
        os.close(fd)
    key = parse_key(text)
    if key is None:
        raise KeyFileError(f"the key file {path} must hold {2 * KEY_BYTES} hex digits and at most a line end "
                           f"(a {KEY_BYTES}-byte key)")
    return key
