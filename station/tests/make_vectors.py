"""Write station/tests/proto_vectors.txt: datagrams of every kind sealed by the Python side (live.protocol), and
station/tests/handshake_vectors.txt: the keys of a handshake (live.handshake).

Run it when the wire format changes (``python station/tests/make_vectors.py``); the C side
(station/tests/test_proto.c) and the Python side (tests/test_live_protocol.py) are each held to the file,
the Python side also against literal offsets and the standard library's HMAC.
"""

from pathlib import Path

from live import handshake as H
from live import protocol

KEY_A = bytes(range(32))
KEY_B = bytes([0x8F] * 16 + [0x3C] * 16)
A, B = 0x0123456789ABCDEF, 0xFEDCBA9876543210

SAMPLES = tuple(protocol.Sample(t=12345.678901 + 1e-3 * k, expert=(0.1 * k, -0.001, 0.00025),
                         trainee=(0.1 * k + 0.003, 0.0, -0.0), reference=(0.0, 0.0, 0.0), omega=k / 9,
                         flags=16 if k == 4 else 1, events=1280 if k == 4 else 0) for k in range(10))
MESSAGES = [
    (protocol.Hello(dt=0.001, window_samples=1000, reference=0, rmse_limit=0.002, max_authority=1.0, rate_limit=1.0,
             batch=10, nonce=bytes(range(100, 132))), A, 1, KEY_A),
    (protocol.Hello(dt=0.002, window_samples=500, reference=1, rmse_limit=0.0033, max_authority=0.8, rate_limit=0.5,
             batch=5, v_max=0.3, a_max=8.0, step_max=0.12, d_rate_max=0.05, d_band=0.001, bridge_samples=3,
             workspace=(0.1, 0.15, 0.08), decision_timeout=0.2, server_timeout=2.5, nonce=bytes([0xEE] * 32)), B, 7,
     KEY_B),
    (protocol.Telemetry(first_tick=4000, samples=(protocol.Sample(4.0, (0.01, -0.02, 0.03), (0.011, -0.019, 0.0305),
                                                      (0.01, -0.02, 0.03), 0.5, 1, 0),)), A, 2, KEY_A),
    (protocol.Telemetry(first_tick=12345678901, samples=SAMPLES), A, 3, KEY_A),
    (protocol.Decision(window=4, omega_target=0.81, proposed=0.9, skill=0.92, valid_until_tick=6000,
                       filter_flags=1), A, 1, KEY_A),
    (protocol.Decision(window=2**40 + 1, omega_target=0.0, proposed=0.0, skill=0.0, valid_until_tick=2**63), B,
     protocol.SEQ_JUMP, KEY_B),
    (protocol.Ack(window=4, decision_seq=1, status=0), A, 4, KEY_A),
    (protocol.Ack(window=9, decision_seq=17, status=1), B, 8, KEY_B),
    (protocol.Bye(ticks=200000, windows=200, mean_omega=0.5346, stop_reason=0, violations=0), A, 5, KEY_A),
    (protocol.Refuse(code=1, reason="rig: rate_limit 2 (the rig's 1)", echo=bytes(range(100, 132))), A, 2, KEY_A),
    (protocol.Refuse(code=2, reason="ζ ε out of range: " + "x" * 80, echo=bytes(32)), B, 3, KEY_B),  # cut to 55 bytes
    (protocol.Challenge(echo=bytes(range(100, 132)), nonce=bytes(range(200, 232)), issued=123456789,
                 cookie=bytes(range(16))), A, 3, KEY_A),
]
HELLO_PAYLOAD = protocol.encode(MESSAGES[0][0])[1]
CHALLENGE_PAYLOAD = protocol.encode(MESSAGES[-1][0])[1]
MESSAGES.append((protocol.Answer(HELLO_PAYLOAD, CHALLENGE_PAYLOAD), A, 9, KEY_A))
MESSAGES.append((protocol.Accept(nonce=bytes(range(200, 232))), A, 1, KEY_B))


def main() -> None:
    lines = ["# Protocol v4 test vectors, checked by tests/test_live_protocol.py (Python) and "
             "station/tests/test_proto.c (C).",
             "# One datagram per line: kind session(hex) seq key(hex) payload(hex) datagram(hex); the line above names "
             "its fields.", "# Written by station/tests/make_vectors.py."]
    for msg, session, seq, key in MESSAGES:
        kind, payload = protocol.encode(msg)
        lines.append(f"# {msg!r}")
        sealed = protocol.seal(msg, session, seq, key).hex()
        lines.append(f"{kind} {session:016x} {seq} {key.hex()} {payload.hex()} {sealed}")
    here = Path(__file__).resolve().parent
    (here / "proto_vectors.txt").write_text("\n".join(lines) + "\n")
    hs = H.handshake_keys(KEY_A)
    up, down = H.session_keys(KEY_A, HELLO_PAYLOAD, CHALLENGE_PAYLOAD)
    keys = ["# Protocol v4 handshake vectors (live.handshake), checked by tests/test_live_protocol.py and "
            "station/tests/test_proto.c.",
            "# name hex; the session keys are of the first HELLO and the CHALLENGE of proto_vectors.txt, key A.",
            f"key {KEY_A.hex()}", f"hello_key {hs.hello.hex()}", f"challenge_key {hs.challenge.hex()}",
            f"hello_payload {HELLO_PAYLOAD.hex()}", f"challenge_payload {CHALLENGE_PAYLOAD.hex()}",
            f"up {up.hex()}", f"down {down.hex()}"]
    (here / "handshake_vectors.txt").write_text("\n".join(keys) + "\n")


if __name__ == "__main__":
    main()
