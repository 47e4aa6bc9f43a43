"""The engagement server's wire format: versioned, fixed-size, little-endian UDP datagrams.

Each console sends one **sample** per haptic tick; the server answers each
sample it used with one **command**.  Both are plain C structs (no padding
surprises: every field sits on its natural alignment), so a C/C++ station
reads and writes them with one ``memcpy`` (see ``examples/c_client/``).

Sample, console → server (48 bytes)::

    offset  size  type     field
    0       2     char[2]  magic "DT"
    2       1     uint8    version (1)
    3       1     uint8    kind: 1 = sample
    4       1     uint8    console: 0 expert, 1 trainee, 2 desired trajectory
    5       1     uint8    status: bit 0 device fault (sample unusable), bit 1 end of session
    6       2     uint16   reserved, 0
    8       4     uint32   seq: the tick number; all consoles of a station number their samples alike
    12      4     -        reserved, 0
    16      8     float64  timestamp (s, the station's clock)
    24      24    float64  position x, y, z (m, console frame)

Command, server → console (72 bytes)::

    0       2     char[2]  magic "DT"
    2       1     uint8    version (1)
    3       1     uint8    kind: 2 = command
    4       1     uint8    console (echo)
    5       1     uint8    flags, see ``FLAG_*``
    6       2     uint16   reserved, 0
    8       4     uint32   seq (echo)
    12      4     uint32   decision window index
    16      8     float64  timestamp (echo)
    24      24    float64  command X_R x, y, z (m, console frame), Eq. (1)
    48      8     float64  ω applied at this tick
    56      8     float64  Φ_Δ, the online skill so far
    64      8     float64  server time of the reply (s, monotonic clock)

A datagram of another size, magic, version or kind is *malformed* and dropped.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = [
    "VERSION", "MAGIC", "SAMPLE", "COMMAND", "EXPERT", "TRAINEE", "DESIRED", "CONSOLE_NAMES",
    "STATUS_FAULT", "STATUS_END", "FLAG_TRAINEE_FALLBACK", "FLAG_EXPERT_HOLD", "FLAG_STOPPED", "FLAG_GUARD",
    "FLAG_LATE", "FLAG_DECISION", "SAMPLE_SIZE", "COMMAND_SIZE", "Sample", "Command", "ProtocolError",
    "pack_sample", "unpack_sample", "pack_command", "unpack_command",
]

VERSION = 1
MAGIC = b"DT"
SAMPLE, COMMAND = 1, 2
EXPERT, TRAINEE, DESIRED = 0, 1, 2
CONSOLE_NAMES = {EXPERT: "expert", TRAINEE: "trainee", DESIRED: "desired"}

STATUS_FAULT = 1 << 0
"""Sample status: the station marks its sample unusable (device fault, button released)."""
STATUS_END = 1 << 1
"""Sample status: the station ends the session; the server stops after this tick."""

FLAG_TRAINEE_FALLBACK = 1 << 0
"""ω = 0 at this tick (the expert alone): the trainee's sample was missing, late or unusable, or the expert's."""
FLAG_EXPERT_HOLD = 1 << 1
"""The expert's sample was missing: the last expert position is held and ω = 0 at this tick."""
FLAG_STOPPED = 1 << 2
"""The session has stopped (stale or unusable expert, end of session): the command is the last one, held."""
FLAG_GUARD = 1 << 3
"""The budget guard lowered ω at this tick."""
FLAG_LATE = 1 << 4
"""This sample arrived after its tick had run without it; the reply carries that tick's command."""
FLAG_DECISION = 1 << 5
"""A new decision window started at this tick."""

_SAMPLE = struct.Struct("<2sBBBBHI4xd3d")
_COMMAND = struct.Struct("<2sBBBBHIId3dddd")
SAMPLE_SIZE = _SAMPLE.size
COMMAND_SIZE = _COMMAND.size
assert SAMPLE_SIZE == 48 and COMMAND_SIZE == 72


class ProtocolError(ValueError):
    """A datagram that is not a valid packet of this protocol version."""


@dataclass(frozen=True)
class Sample:
    """One console sample."""

    console: int
    seq: int
    timestamp: float
    position: tuple[float, float, float]
    status: int = 0


@dataclass(frozen=True)
class Command:
    """The server's answer to one sample."""

    console: int
    seq: int
    window: int
    timestamp: float
    command: tuple[float, float, float]
    omega: float
    phi: float
    server_time: float
    flags: int = 0


def pack_sample(console: int, seq: int, timestamp: float, position, status: int = 0) -> bytes:
    """A sample datagram (48 bytes)."""
    if console not in CONSOLE_NAMES:
        raise ProtocolError(f"console must be one of {sorted(CONSOLE_NAMES)}, got {console!r}")
    if not 0 <= seq < 2**32:
        raise ProtocolError(f"seq must fit in uint32, got {seq!r}")
    x, y, z = position
    return _SAMPLE.pack(MAGIC, VERSION, SAMPLE, console, status, 0, seq, timestamp, x, y, z)


def unpack_sample(data: bytes | bytearray | memoryview) -> Sample:
    """Parse a sample datagram; :class:`ProtocolError` names what is wrong."""
    if len(data) != SAMPLE_SIZE:
        raise ProtocolError(f"a sample is {SAMPLE_SIZE} bytes, got {len(data)}")
    magic, version, kind, console, status, _, seq, t, x, y, z = _SAMPLE.unpack(data)
    _check_header(magic, version, kind, SAMPLE)
    if console not in CONSOLE_NAMES:
        raise ProtocolError(f"unknown console id {console} (0 expert, 1 trainee, 2 desired)")
    if not math.isfinite(t):
        raise ProtocolError("the timestamp is not finite")
    return Sample(console, seq, t, (x, y, z), status)


def pack_command(console: int, seq: int, window: int, timestamp: float, command, omega: float, phi: float,
                 server_time: float, flags: int = 0, into: bytearray | None = None) -> bytes | bytearray:
    """A command datagram (72 bytes); with ``into`` (a preallocated bytearray) it is written in place."""
    x, y, z = command
    args = (MAGIC, VERSION, COMMAND, console, flags, 0, seq, window, timestamp, x, y, z, omega, phi, server_time)
    if into is None:
        return _COMMAND.pack(*args)
    _COMMAND.pack_into(into, 0, *args)
    return into


def unpack_command(data: bytes | bytearray | memoryview) -> Command:
    """Parse a command datagram."""
    if len(data) != COMMAND_SIZE:
        raise ProtocolError(f"a command is {COMMAND_SIZE} bytes, got {len(data)}")
    magic, version, kind, console, flags, _, seq, window, t, x, y, z, omega, phi, st = _COMMAND.unpack(data)
    _check_header(magic, version, kind, COMMAND)
    return Command(console, seq, window, t, (x, y, z), omega, phi, st, flags)


def _check_header(magic: bytes, version: int, kind: int, want: int) -> None:
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this server speaks {VERSION}")
    if kind != want:
        raise ProtocolError(f"packet kind {kind}, expected {want}")
