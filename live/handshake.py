"""The session handshake of protocol v4: fresh keys for every session from the long-term key and two nonces.

.. code-block:: text

    station                                                   server
      HELLO(settings, n_s)            under K_hello       ──▶   settings checked; nothing kept
      ◀──  CHALLENGE(n_s, n_v, issued, cookie)  or  REFUSE(why, n_s)   under K_challenge
      ANSWER(HELLO payload, CHALLENGE payload)  under K_up ──▶   cookie and age checked, K_up derived, tag
                                                                 verified: the session is bound
      ◀──  ACCEPT(n_v)  under K_down                   (again for each repeated ANSWER; the station's loop starts)
      TELEMETRY, ACK, BYE  under K_up  ──▶        ◀──  DECISION under K_down

The keys (HKDF-SHA256, RFC 5869), with K the long-term key of the key file:

.. math::

    PRK_0 = \\mathrm{Extract}(\\text{"dualtrain protocol 4"}, K),\\quad
    K_{hello} = \\mathrm{Expand}(PRK_0, \\text{"hello station to server"}),\\quad
    K_{challenge} = \\mathrm{Expand}(PRK_0, \\text{"challenge server to station"})

    T = \\mathrm{SHA256}(\\text{HELLO payload} \\| \\text{CHALLENGE payload}),\\quad
    PRK = \\mathrm{Extract}(T, K),\\quad
    K_{up} = \\mathrm{Expand}(PRK, \\text{"session station to server"}),\\quad
    K_{down} = \\mathrm{Expand}(PRK, \\text{"session server to station"})

Why a recording of another session is worthless here: every datagram of a session is tagged under K_up or
K_down, which depend on the server's nonce n_v, fresh for the CHALLENGE that session answered; a replayed HELLO
only gets a new CHALLENGE, which cannot be answered without K; a replayed ANSWER carries a cookie older than
:attr:`Challenger.lifetime_s` (or, within it, binds the same keys again, to the same station's session); and a
replayed CHALLENGE or REFUSE echoes a nonce the station never sent.  No role's key is another's (one HKDF label
each), and the long-term key itself tags nothing.  The server keeps no state before an ANSWER verifies (the
cookie is its MAC under a per-process secret), so no number of HELLOs can crowd a real station out.  A station
whose ANSWERs are all lost (a flood, a restarted server) gets no ACCEPT and starts over with a new nonce before
the cookie expires, rather than repeating an ANSWER that can no longer be taken.

One long-term key belongs to one server: two servers holding the same key can answer each other's stations
(a CHALLENGE or REFUSE names no server).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import time
from dataclasses import dataclass

from . import protocol

__all__ = ["hkdf_extract", "hkdf_expand", "HandshakeKeys", "handshake_keys", "session_keys", "StationHandshake",
           "Challenger"]


def hkdf_extract(salt: bytes, ikm: bytes) -> bytes:
    """HKDF-Extract (RFC 5869 §2.2): ``PRK = HMAC-SHA256(salt, IKM)``; an empty salt is 32 zero bytes."""
    return hmac.new(salt or bytes(32), ikm, hashlib.sha256).digest()


def hkdf_expand(prk: bytes, info: bytes, length: int = 32) -> bytes:
    """HKDF-Expand (RFC 5869 §2.3): ``T(i) = HMAC-SHA256(PRK, T(i−1) ‖ info ‖ i)``, the first ``length`` bytes."""
    if not 0 < length <= 255 * 32 or len(info) > 128:  # (the C side's limits: its info buffer is 128 bytes)
        raise ValueError(f"HKDF-Expand gives 1 to {255 * 32} bytes with at most 128 of info, asked for {length} with "
                         f"{len(info)}")
    out, t = b"", b""
    for i in range(1, -(-length // 32) + 1):
        t = hmac.new(prk, t + info + bytes([i]), hashlib.sha256).digest()  # T(i)
        out += t
    return out[:length]


@dataclass(frozen=True)
class HandshakeKeys:
    """The two handshake keys of a long-term key: the station's for HELLO, the server's for CHALLENGE and REFUSE."""

    hello: bytes
    challenge: bytes


def handshake_keys(key: bytes) -> HandshakeKeys:
    """K_hello and K_challenge of the long-term ``key``."""
    protocol._check_key(key)
    prk = hkdf_extract(b"dualtrain protocol 4", key)
    return HandshakeKeys(hkdf_expand(prk, b"hello station to server"), hkdf_expand(prk, b"challenge server to station"))


def session_keys(key: bytes, hello_payload: bytes, challenge_payload: bytes) -> tuple[bytes, bytes]:
    """``(K_up, K_down)`` of the session whose HELLO and CHALLENGE payloads are given."""
    protocol._check_key(key)
    prk = hkdf_extract(hashlib.sha256(bytes(hello_payload) + bytes(challenge_payload)).digest(), key)
    return hkdf_expand(prk, b"session station to server"), hkdf_expand(prk, b"session server to station")


class StationHandshake:
    """The station's side in Python (the C station has its own): for tests, the fault tools and Python stations.

    ``hello_datagram()`` → send; ``take(reply)`` with the server's reply (a :class:`~live.protocol.Challenge`
    derives the session's keys; a :class:`~live.protocol.Refuse` is returned as is); ``answer_datagram()`` → send;
    then ``accepted(reply)`` with the server's ACCEPT, ``seal(message)`` for the station's datagrams and
    ``receiver()`` for the server's decisions.  Only the first CHALLENGE is taken (as the C station does).
    """

    def __init__(self, key: bytes, hello: protocol.Hello, session: int | None = None,
                 nonce: bytes | None = None) -> None:
        from dataclasses import replace

        self.key, self._hs = bytes(key), handshake_keys(key)
        self.session = int.from_bytes(os.urandom(8), "little") if session is None else int(session)
        self.hello = replace(hello, nonce=os.urandom(protocol.NONCE_BYTES) if nonce is None else bytes(nonce))
        self.hello_payload = protocol.encode(self.hello)[1]
        self.seq = 0
        self.up: bytes | None = None
        self.down: bytes | None = None
        self.challenge_payload: bytes | None = None

    def _next(self) -> int:
        self.seq += 1
        return self.seq

    def hello_datagram(self) -> bytes:
        """The HELLO, under K_hello (each copy with a new sequence number)."""
        return protocol.seal(self.hello, self.session, self._next(), self._hs.hello)

    def take(self, datagram: bytes):
        """Open the server's reply; a CHALLENGE for this HELLO derives the session's keys.  Raises
        :class:`~live.protocol.Dropped` for anything else (a reply to another HELLO is "replayed")."""
        kinds = {protocol.CHALLENGE, protocol.REFUSE}
        _, msg = protocol.Receiver(self._hs.challenge, self.session, kinds).open(datagram)
        if msg.echo != self.hello.nonce:  # the echo, not a sequence number, ties a reply to this HELLO
            raise protocol.Dropped("replayed", "a reply to another HELLO")
        if isinstance(msg, protocol.Challenge) and self.up is not None:
            raise protocol.Dropped("replayed", "a second CHALLENGE for this HELLO")
        if isinstance(msg, protocol.Challenge):
            self.challenge_payload = protocol.encode(msg)[1]
            self.up, self.down = session_keys(self.key, self.hello_payload, self.challenge_payload)
            self._down_rx = protocol.Receiver(self.down, self.session, {protocol.ACCEPT, protocol.DECISION})
        return msg

    def accepted(self, datagram: bytes) -> bool:
        """Whether ``datagram`` is the server's ACCEPT of this session (raises :class:`~live.protocol.Dropped` for
        anything that does not open)."""
        _, msg = self._down_rx.open(datagram)
        ours = self.challenge_payload[protocol.NONCE_BYTES:2 * protocol.NONCE_BYTES]
        return isinstance(msg, protocol.Accept) and msg.nonce == ours

    def answer_datagram(self) -> bytes:
        """The ANSWER, under K_up (after :meth:`take` took a CHALLENGE)."""
        if self.up is None:
            raise RuntimeError("no CHALLENGE taken yet")
        return self.seal(protocol.Answer(self.hello_payload, self.challenge_payload))

    def seal(self, message) -> bytes:
        """A session datagram of the station (TELEMETRY, ACK, BYE, ANSWER), under K_up."""
        if self.up is None:
            raise RuntimeError("no CHALLENGE taken yet")
        return protocol.seal(message, self.session, self._next(), self.up)

    def receiver(self) -> protocol.Receiver:
        """The receiver of the server's datagrams of this session (its ACCEPT and DECISIONs, under K_down)."""
        return self._down_rx


class Challenger:
    """The server's side, stateless until an ANSWER verifies.

    Parameters
    ----------
    key : bytes
        The long-term key.
    lifetime_s : float
        How long a CHALLENGE may be answered (s).
    """

    def __init__(self, key: bytes, lifetime_s: float = protocol.CHALLENGE_LIFETIME_S) -> None:
        self.key, self.keys, self.lifetime_s = bytes(key), handshake_keys(key), float(lifetime_s)
        self._secret = os.urandom(32)  # the cookie's key: this process's own, never sent, never derived from K

    def open_hello(self, datagram: bytes) -> tuple[int, protocol.Hello]:
        """``(session, hello)`` of an authentic HELLO (no replay window: a repeated HELLO only gets a new CHALLENGE,
        which nobody without the key can answer); raises :class:`~live.protocol.Dropped` otherwise."""
        head = protocol.peek_header(datagram)
        session = head[1] if head else 0
        _, msg = protocol.Receiver(self.keys.hello, session, {protocol.HELLO}).open(datagram)
        return session, msg

    def _cookie(self, hello_payload: bytes, nonce: bytes, issued: int, session: int) -> bytes:
        body = hello_payload + nonce + issued.to_bytes(8, "little") + session.to_bytes(8, "little")
        return hmac.new(self._secret, body, hashlib.sha256).digest()[:protocol.COOKIE_BYTES]

    def _seal(self, message, session: int) -> bytes:
        # sequence number 1 always: a reply is tied to its HELLO by the echoed nonce (the station keeps no window)
        return protocol.seal(message, session, 1, self.keys.challenge)

    def challenge(self, session: int, hello: protocol.Hello) -> bytes:
        """The CHALLENGE datagram answering ``hello`` (a fresh server nonce)."""
        nonce, issued = os.urandom(protocol.NONCE_BYTES), int(time.monotonic() * 1000)
        cookie = self._cookie(protocol.encode(hello)[1], nonce, issued, session)
        return self._seal(protocol.Challenge(hello.nonce, nonce, issued, cookie), session)

    def refuse(self, session: int, hello: protocol.Hello, code: int, why: str) -> bytes:
        """The REFUSE datagram answering ``hello``."""
        return self._seal(protocol.Refuse(code, why, hello.nonce), session)

    def open_answer(self, datagram: bytes) -> tuple[int, protocol.Hello, protocol.Challenge, bytes, protocol.Receiver]:
        """Check an ANSWER: its cookie is this process's and younger than :attr:`lifetime_s`, it answers the HELLO
        it carries, and its tag verifies under the K_up of that transcript.  Returns ``(session, hello, challenge,
        K_down, receiver)`` (the receiver, under K_up, having taken the ANSWER's sequence number); raises
        :class:`~live.protocol.Dropped` otherwise (a stale cookie is "replayed", a wrong one "forged")."""
        head = protocol.peek_header(datagram)
        n = protocol.HEADER_BYTES + protocol.HELLO_BYTES + protocol.CHALLENGE_BYTES
        if head is None or head[0] != protocol.ANSWER or len(datagram) != n + protocol.TAG_BYTES:
            raise protocol.Dropped("malformed", "not an answer")
        session = head[1]
        answer = protocol.decode_payload(protocol.ANSWER, datagram[protocol.HEADER_BYTES:n])
        challenge, hello = answer.challenge, answer.hello
        want = self._cookie(answer.hello_payload, challenge.nonce, challenge.issued, session)
        if not hmac.compare_digest(want, challenge.cookie) or challenge.echo != hello.nonce:
            raise protocol.Dropped("forged", "not this server's challenge")
        age = time.monotonic() * 1000 - challenge.issued
        if not 0 <= age <= self.lifetime_s * 1000:
            raise protocol.Dropped("replayed", f"a challenge {age / 1000:.1f} s old")
        up, down = session_keys(self.key, answer.hello_payload, answer.challenge_payload)
        rx = protocol.Receiver(up, session, {protocol.TELEMETRY, protocol.ACK, protocol.BYE, protocol.ANSWER})
        rx.open(datagram)
        return session, hello, challenge, down, rx
