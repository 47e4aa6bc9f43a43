"""Protocol v4 between the station (the 1 kHz loop, C) and the window-rate server: authenticated datagrams.

Every datagram is a 24-byte header, a payload whose size its kind fixes, and a 32-byte tag,
HMAC-SHA256 of everything before it under the key of its role (:mod:`live.handshake`: the long-term key
only derives keys; the handshake's keys, then each session's own, one per direction); little-endian::

    offset  size  field
    0       2     magic "DT"
    2       1     version (4)
    3       1     kind: 1 HELLO, 2 TELEMETRY, 3 DECISION, 4 ACK, 5 BYE, 6 REFUSE, 7 CHALLENGE, 8 ANSWER, 9 ACCEPT
    4       4     uint32 payload bytes
    8       8     uint64 session id (the station's, chosen at start)
    16      8     uint64 sequence number, per sender, from 1, strictly increasing
    24      n     payload
    24 + n  32    HMAC-SHA256(key, bytes 0 .. 24 + n)

The handshake (:mod:`live.handshake`): station → server HELLO (the session's whole settings block: sample period,
window, ε, ζ, rate limit, the continuity contract, the workspace box and the time-outs; and the station's fresh
nonce); server → station CHALLENGE (the nonce echoed, the server's own fresh nonce and a cookie) or REFUSE;
station → server ANSWER (both payloads, under the session's key), which binds the session; server → station
ACCEPT (the server's nonce, under the session's key), after which the station's loop starts.  Then station →
server TELEMETRY (1–10 samples with the core's flags and
ω; losing some only degrades the server's skill estimate), ACK (a decision applied, expired or
refused), BYE (the session's summary).  Server → station: DECISION, one per window, re-sent until
acknowledged or expired; REFUSE (at the handshake), when the server will not decide on the station's
settings (they disagree with its rig, or lie out of range), with the reason in words.  Version 3 extended
version 2's HELLO by the settings block, version 4 added the handshake; an older datagram is malformed here,
and a server names an old station's HELLO as such.

A receiver (:class:`Receiver`) opens a datagram only if its size, magic, version and kind are right,
the kind is one it takes from that peer, the tag verifies (``hmac.compare_digest``), the session is
its own, and its sequence number is new within a 64-packet replay window and at most
:data:`SEQ_JUMP` ahead of the highest; everything else is dropped with a reason and counted, never acted
on.  The replay window advances only on authentic packets, so a forged datagram with sequence number
2⁶⁴ − 1 cannot deny the real sender, nor can an authentic one with a far jump end the session.

The same format is implemented once in C (``station/src/dualtrain_proto.c``); the two are held equal
by the test vectors in ``station/tests/proto_vectors.txt`` and by cross-checks through the binding.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
from dataclasses import astuple, dataclass, field

from shared_control.settings import DEFAULT_SETTINGS, Settings

from .keyfile import KeyFileError, new_key, parse_key, read_key, write_key

__all__ = [
    "VERSION", "HELLO", "TELEMETRY", "DECISION", "ACK", "BYE", "REFUSE", "KIND_NAMES", "HEADER_BYTES", "TAG_BYTES",
    "KEY_BYTES", "MAX_BATCH", "ACK_APPLIED", "ACK_EXPIRED", "ACK_REFUSED", "DROP_REASONS", "Hello", "Sample",
    "Telemetry", "Decision", "Ack", "Bye", "Refuse", "Dropped", "seal", "Receiver", "encode", "decode_payload",
    "is_old_hello", "CHALLENGE", "ANSWER", "ACCEPT", "Challenge", "Answer", "Accept", "NONCE_BYTES", "SEQ_JUMP",
    "peek_header", "CHALLENGE_LIFETIME_S",
    "new_key", "write_key", "read_key", "parse_key", "KeyFileError",
]

VERSION = 4
MAGIC = b"DT"
HELLO, TELEMETRY, DECISION, ACK, BYE, REFUSE, CHALLENGE, ANSWER, ACCEPT = 1, 2, 3, 4, 5, 6, 7, 8, 9
KIND_NAMES = {HELLO: "hello", TELEMETRY: "telemetry", DECISION: "decision", ACK: "ack", BYE: "bye", REFUSE: "refuse",
              CHALLENGE: "challenge", ANSWER: "answer", ACCEPT: "accept"}
CHALLENGE_LIFETIME_S = 2.0
"""How long a CHALLENGE may be answered (s); the station starts over after 3/4 of it without an ACCEPT."""
NONCE_BYTES, COOKIE_BYTES = 32, 16
SEQ_JUMP = 2**20
"""A sequence number more than this ahead of the highest seen is refused (as replayed): no sender skips that many."""
REASON_BYTES = 56
"""The text of a REFUSE, UTF-8, NUL-padded."""
HEADER_BYTES, TAG_BYTES, KEY_BYTES = 24, 32, 32
MAX_BATCH = 10
ACK_APPLIED, ACK_EXPIRED, ACK_REFUSED = 0, 1, 2
DROP_REASONS = ("truncated", "malformed", "unexpected", "forged", "wrong_session", "replayed")
"""Why a datagram was dropped, in the order of the C core's DT_PROTO_* codes 1..6."""

_HEADER = struct.Struct("<2sBBIQQ")
_HELLO = struct.Struct("<dIIdddIIdddddII3ddd32s")
_TEL_HEAD = struct.Struct("<QII")
_SAMPLE = struct.Struct("<d3d3d3ddII")
_DECISION = struct.Struct("<QdddQII")
_ACK = struct.Struct("<QQII")
_BYE = struct.Struct("<QQdII")
_REFUSE = struct.Struct(f"<II{REASON_BYTES}s32s")
_CHALLENGE = struct.Struct("<32s32sQ16s")
HELLO_BYTES, CHALLENGE_BYTES = _HELLO.size, _CHALLENGE.size


@dataclass(frozen=True)
class Hello:
    """HELLO, station → server: the session's settings block (the station's are the ones that hold).

    :meth:`settings` reads it as a :class:`~shared_control.settings.Settings` (checked, each field in its range),
    :meth:`of` writes one."""

    dt: float
    window_samples: int
    reference: int  # the reference's code: its index in shared_control.contracts.REFERENCES (0 expert, 1 desired)
    rmse_limit: float
    max_authority: float
    rate_limit: float
    batch: int
    reserved: int = 0
    v_max: float = DEFAULT_SETTINGS.continuity.v_max
    a_max: float = DEFAULT_SETTINGS.continuity.a_max
    step_max: float = DEFAULT_SETTINGS.continuity.step_max
    d_rate_max: float = DEFAULT_SETTINGS.continuity.d_rate_max
    d_band: float = DEFAULT_SETTINGS.continuity.d_band
    bridge_samples: int = DEFAULT_SETTINGS.continuity.bridge_samples
    reserved2: int = 0
    workspace: tuple[float, float, float] = DEFAULT_SETTINGS.workspace
    decision_timeout: float = DEFAULT_SETTINGS.decision_timeout
    server_timeout: float = DEFAULT_SETTINGS.server_timeout
    nonce: bytes = b""
    """The station's fresh 32 random bytes for this session (a HELLO on the wire needs them; see
    :class:`live.handshake.StationHandshake`)."""

    @classmethod
    def of(cls, settings: Settings, reference: str = "expert", batch: int = MAX_BATCH, nonce: bytes = b"") -> Hello:
        """The HELLO of a station running at ``settings``."""
        c = settings.continuity
        return cls(settings.dt, settings.window_samples, int(reference == "desired"), settings.rmse_limit,
                   settings.max_authority, settings.rate_limit, int(batch), 0, c.v_max, c.a_max, c.step_max,
                   c.d_rate_max, c.d_band, int(c.bridge_samples), 0, tuple(settings.workspace),
                   settings.decision_timeout, settings.server_timeout, bytes(nonce))

    def settings(self) -> Settings:
        """The block as :class:`~shared_control.settings.Settings`; raises ``ValueError`` naming a field out of range
        (the window is ``window_samples`` of ``dt``)."""
        from shared_control.continuity import ContinuityConfig

        if not (isinstance(self.window_samples, int) and 1 <= self.window_samples <= 10**6):
            raise ValueError(f"HELLO window_samples must lie in [1, 10^6], got {self.window_samples!r}")
        if not (math.isfinite(self.dt) and 1e-6 <= self.dt <= 1.0):
            raise ValueError(f"HELLO dt must be a number in [1e-6, 1] s, got {self.dt!r}")
        if not (math.isfinite(self.window_samples * self.dt) and self.window_samples * self.dt <= 3600.0):
            raise ValueError(f"HELLO window ({self.window_samples} samples of {self.dt!r} s) must be at most 3600 s")
        if self.reference not in (0, 1) or not 1 <= self.batch <= MAX_BATCH:
            raise ValueError(f"HELLO reference must be 0 or 1 and batch in [1, {MAX_BATCH}], got {self.reference}, "
                             f"{self.batch}")
        cont = ContinuityConfig(v_max=self.v_max, a_max=self.a_max, step_max=self.step_max,
                                d_rate_max=self.d_rate_max, d_band=self.d_band, bridge_samples=self.bridge_samples)
        return Settings(dt=self.dt, window=self.window_samples * self.dt, rmse_limit=self.rmse_limit,
                        max_authority=self.max_authority, rate_limit=self.rate_limit, continuity=cont,
                        workspace=tuple(self.workspace), decision_timeout=self.decision_timeout,
                        server_timeout=self.server_timeout)


@dataclass(frozen=True)
class Sample:
    """One sample of TELEMETRY: time (s), X_E, X_T as fused, X_ref (m), ω applied, core flags, watchdog events."""

    t: float
    expert: tuple[float, float, float]
    trainee: tuple[float, float, float]
    reference: tuple[float, float, float]
    omega: float
    flags: int
    events: int


@dataclass(frozen=True)
class Telemetry:
    """TELEMETRY, station → server: 1–10 consecutive samples from station tick ``first_tick`` on."""

    first_tick: int
    samples: tuple[Sample, ...]
    reserved: int = 0


@dataclass(frozen=True)
class Decision:
    """DECISION, server → station: the filtered target ζ·ω̂ for ``window``, valid until a station tick."""

    window: int
    omega_target: float
    proposed: float
    skill: float
    valid_until_tick: int
    filter_flags: int = 0
    reserved: int = 0


@dataclass(frozen=True)
class Ack:
    """ACK, station → server: what became of the decision with sequence number ``decision_seq``."""

    window: int
    decision_seq: int
    status: int
    reserved: int = 0


@dataclass(frozen=True)
class Bye:
    """BYE, station → server: the session ended."""

    ticks: int
    windows: int
    mean_omega: float
    stop_reason: int
    violations: int


@dataclass(frozen=True)
class Refuse:
    """REFUSE, server → station: the server will not decide on this session's settings; ``reason`` says why."""

    code: int
    """1: the settings disagree with the server's rig; 2: a setting is out of range."""
    reason: str
    echo: bytes = b""
    """The refused HELLO's nonce: a station takes a REFUSE only for its own HELLO."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "reason", _fit(self.reason))


@dataclass(frozen=True)
class Challenge:
    """CHALLENGE, server → station: the answer to the HELLO whose nonce is ``echo``.

    ``nonce`` is the server's, fresh; ``issued`` (the server's clock, ms) and ``cookie`` (its MAC over the HELLO
    and the rest, under a secret it never sends) let the server check an ANSWER without keeping any state."""

    echo: bytes
    nonce: bytes
    issued: int
    cookie: bytes


@dataclass(frozen=True)
class Answer:
    """ANSWER, station → server, under the session's key K_up: the HELLO's and the CHALLENGE's payloads as sent."""

    hello_payload: bytes
    challenge_payload: bytes

    @property
    def hello(self) -> Hello:
        """The HELLO answered."""
        return decode_payload(HELLO, self.hello_payload)

    @property
    def challenge(self) -> Challenge:
        """The CHALLENGE answered."""
        return decode_payload(CHALLENGE, self.challenge_payload)


@dataclass(frozen=True)
class Accept:
    """ACCEPT, server → station, under the session's key K_down: the session is bound (the server's nonce echoed)."""

    nonce: bytes


def _fit(text: str) -> str:
    """``text`` cut to what a REFUSE carries (at most REASON_BYTES − 1 bytes of UTF-8, whole characters)."""
    raw = str(text).encode("utf-8")[: REASON_BYTES - 1]
    return raw.decode("utf-8", errors="ignore")


REFUSE_RIG, REFUSE_RANGE = 1, 2
"""REFUSE codes: the settings disagree with the server's rig; a setting is out of range."""

_TYPES = {HELLO: Hello, TELEMETRY: Telemetry, DECISION: Decision, ACK: Ack, BYE: Bye, REFUSE: Refuse,
          CHALLENGE: Challenge, ANSWER: Answer, ACCEPT: Accept}


class Dropped(Exception):
    """A datagram that was not opened; ``reason`` is one of :data:`DROP_REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def payload_bytes(kind: int, count: int = 1) -> int:
    """The payload size of a kind (TELEMETRY: of ``count`` samples)."""
    return {HELLO: _HELLO.size, DECISION: 48, ACK: 24, BYE: 32, REFUSE: _REFUSE.size, CHALLENGE: _CHALLENGE.size,
            ANSWER: _HELLO.size + _CHALLENGE.size, ACCEPT: NONCE_BYTES}.get(
        kind, 16 + _SAMPLE.size * count if kind == TELEMETRY else 0)


def encode(message) -> tuple[int, bytes]:
    """A payload message → ``(kind, payload bytes)``."""
    if isinstance(message, Hello):
        v = astuple(message)
        return HELLO, _HELLO.pack(*v[:15], *message.workspace, message.decision_timeout, message.server_timeout,
                                  _nonce(message.nonce, "HELLO nonce"))
    if isinstance(message, Refuse):
        return REFUSE, _REFUSE.pack(message.code, 0, message.reason.encode("utf-8"), _nonce(message.echo, "echo"))
    if isinstance(message, Challenge):
        if not (isinstance(message.cookie, bytes) and len(message.cookie) == COOKIE_BYTES):
            raise ValueError(f"a CHALLENGE's cookie is {COOKIE_BYTES} bytes")
        return CHALLENGE, _CHALLENGE.pack(_nonce(message.echo, "echo"), _nonce(message.nonce, "server nonce"),
                                          message.issued, message.cookie)
    if isinstance(message, Answer):
        if len(message.hello_payload) != _HELLO.size or len(message.challenge_payload) != _CHALLENGE.size:
            raise ValueError("an ANSWER carries a HELLO's and a CHALLENGE's payloads")
        return ANSWER, bytes(message.hello_payload) + bytes(message.challenge_payload)
    if isinstance(message, Accept):
        return ACCEPT, _nonce(message.nonce, "server nonce")
    if isinstance(message, Telemetry):
        n = len(message.samples)
        if not 1 <= n <= MAX_BATCH:
            raise ValueError(f"a telemetry datagram carries 1 to {MAX_BATCH} samples, got {n}")
        rows = [_SAMPLE.pack(s.t, *s.expert, *s.trainee, *s.reference, s.omega, s.flags, s.events)
                for s in message.samples]
        return TELEMETRY, _TEL_HEAD.pack(message.first_tick, n, message.reserved) + b"".join(rows)
    if isinstance(message, Decision):
        return DECISION, _DECISION.pack(*astuple(message))
    if isinstance(message, Ack):
        return ACK, _ACK.pack(*astuple(message))
    if isinstance(message, Bye):
        return BYE, _BYE.pack(*astuple(message))
    raise TypeError(f"not a protocol v4 message: {type(message).__name__}")


def decode_payload(kind: int, payload: bytes):
    """The inverse of :func:`encode`; raises :class:`Dropped` ("malformed") on a size or count out of range."""
    n = len(payload)
    if kind == TELEMETRY:
        if n < 16 + _SAMPLE.size or (n - 16) % _SAMPLE.size or (n - 16) // _SAMPLE.size > MAX_BATCH:
            raise Dropped("malformed", f"telemetry payload of {n} bytes")
        first, count, reserved = _TEL_HEAD.unpack_from(payload)
        if count != (n - 16) // _SAMPLE.size:
            raise Dropped("malformed", f"telemetry count {count} for {n} bytes")
        samples = []
        for j in range(count):
            v = _SAMPLE.unpack_from(payload, 16 + j * _SAMPLE.size)
            samples.append(Sample(v[0], v[1:4], v[4:7], v[7:10], v[10], v[11], v[12]))
        return Telemetry(first, tuple(samples), reserved)
    if kind == ACCEPT:
        if n != NONCE_BYTES:
            raise Dropped("malformed", f"accept payload of {n} bytes")
        return Accept(bytes(payload))
    if kind == ANSWER:
        if n != _HELLO.size + _CHALLENGE.size:
            raise Dropped("malformed", f"answer payload of {n} bytes")
        return Answer(bytes(payload[:_HELLO.size]), bytes(payload[_HELLO.size:]))
    fmt = {HELLO: _HELLO, DECISION: _DECISION, ACK: _ACK, BYE: _BYE, REFUSE: _REFUSE, CHALLENGE: _CHALLENGE}.get(kind)
    if fmt is None or n != fmt.size:
        raise Dropped("malformed", f"kind {kind} with a payload of {n} bytes")
    v = fmt.unpack(payload)
    if kind == HELLO:
        return Hello(*v[:15], tuple(v[15:18]), v[18], v[19], v[20])
    if kind == REFUSE:
        return Refuse(v[0], v[2][:REASON_BYTES - 1].split(b"\0", 1)[0].decode("utf-8", errors="replace"), v[3])
    if kind == CHALLENGE:
        return Challenge(*v)
    return _TYPES[kind](*v)


def _nonce(value: bytes, name: str) -> bytes:
    if not (isinstance(value, (bytes, bytearray)) and len(value) == NONCE_BYTES):
        raise ValueError(f"a {name} is {NONCE_BYTES} bytes (fresh random ones: os.urandom), got "
                         f"{len(value) if isinstance(value, (bytes, bytearray)) else type(value).__name__}")
    return bytes(value)


def is_old_hello(datagram: bytes) -> int | None:
    """The protocol version (2 or 3) of ``datagram`` when it looks like an older station's HELLO, else None."""
    if len(datagram) >= HEADER_BYTES and datagram[:2] == MAGIC and datagram[2] in (2, 3) and datagram[3] == HELLO:
        return datagram[2]
    return None


def peek_header(datagram: bytes) -> tuple[int, int] | None:
    """``(kind, session)`` of a datagram of this version, read without authenticating it (to pick the key that
    opens it); None when it is not even a header of this protocol."""
    if len(datagram) < HEADER_BYTES + TAG_BYTES or datagram[:2] != MAGIC or datagram[2] != VERSION:
        return None
    return datagram[3], int.from_bytes(datagram[8:16], "little")


def seal(message, session: int, seq: int, key: bytes) -> bytes:
    """The datagram carrying ``message``: header, payload and its HMAC-SHA256 tag under ``key``."""
    _check_key(key)
    if not (0 < seq < 2**64 and 0 <= session < 2**64):
        raise ValueError(f"seq must lie in [1, 2^64) and session in [0, 2^64), got {seq}, {session}")
    kind, payload = encode(message)
    head = _HEADER.pack(MAGIC, VERSION, kind, len(payload), session, seq) + payload
    return head + hmac.new(key, head, hashlib.sha256).digest()


@dataclass
class Receiver:
    """Opens the datagrams of one peer: authenticates, checks the session and the replay window, counts drops.

    Parameters
    ----------
    key : bytes
        The 32-byte key of the peer's role (:mod:`live.handshake`).
    session : int
        The session id the datagrams must carry.
    kinds : set of int
        The kinds this receiver takes from its peer (a station takes DECISION only).
    """

    key: bytes
    session: int
    kinds: frozenset[int]
    highest: int = 0
    seen: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: {r: 0 for r in DROP_REASONS})
    accepted: int = 0

    def __post_init__(self) -> None:
        _check_key(self.key)
        self.kinds = frozenset(self.kinds)

    def open(self, datagram: bytes):
        """``(seq, message)`` of an authentic, fresh datagram; raises :class:`Dropped` (and counts it) otherwise."""
        try:
            seq, msg = self._open(bytes(datagram))
        except Dropped as e:
            self.dropped[e.reason] += 1
            raise
        self.accepted += 1
        return seq, msg

    def _open(self, buf: bytes):
        if len(buf) < HEADER_BYTES + TAG_BYTES:
            raise Dropped("truncated", f"{len(buf)} bytes")
        magic, version, kind, n, session, seq = _HEADER.unpack_from(buf)
        if magic != MAGIC or version != VERSION or kind not in _TYPES:
            raise Dropped("malformed", f"magic {magic!r}, version {version}, kind {kind}")
        if not _size_ok(kind, n):
            raise Dropped("malformed", f"kind {kind} with a payload of {n} bytes")
        if len(buf) != HEADER_BYTES + n + TAG_BYTES:
            raise Dropped("truncated", f"{len(buf)} bytes for a payload of {n}")
        if kind not in self.kinds:
            raise Dropped("unexpected", KIND_NAMES[kind])
        body = buf[: HEADER_BYTES + n]
        if not hmac.compare_digest(hmac.new(self.key, body, hashlib.sha256).digest(), buf[HEADER_BYTES + n:]):
            raise Dropped("forged")
        if session != self.session:
            raise Dropped("wrong_session", f"{session:#x}")
        if not self._fresh(seq):
            raise Dropped("replayed", f"seq {seq}")
        self._take(seq)  # authentic and fresh: its number is used, even if its payload proves inconsistent
        return seq, decode_payload(kind, body[HEADER_BYTES:])

    def _fresh(self, seq: int) -> bool:
        if seq == 0:
            return False
        if seq > self.highest:
            return seq - self.highest <= SEQ_JUMP
        age = self.highest - seq
        return age < 64 and not (self.seen >> age) & 1

    def _take(self, seq: int) -> None:
        if seq > self.highest:
            shift = seq - self.highest
            self.seen = 0 if shift >= 64 else (self.seen << shift) & (2**64 - 1)
            self.highest = seq
            self.seen |= 1
        else:
            self.seen |= 1 << (self.highest - seq)


def _size_ok(kind: int, n: int) -> bool:
    if kind == TELEMETRY:
        return 16 + _SAMPLE.size <= n <= 16 + _SAMPLE.size * MAX_BATCH and (n - 16) % _SAMPLE.size == 0
    return n == payload_bytes(kind)


def _check_key(key: bytes) -> None:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
        raise ValueError(f"a key must be {KEY_BYTES} bytes, got "
                         f"{len(key) if isinstance(key, (bytes, bytearray)) else type(key).__name__}")

