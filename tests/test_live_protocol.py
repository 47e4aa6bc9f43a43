"""Protocol v4 (live.protocol, live.handshake, live.keyfile) and its C implementation (dualtrain_proto.c).

Both are checked against the shared vectors in station/tests/proto_vectors.txt and handshake_vectors.txt,
against the standard library's HMAC and RFC 5869's HKDF test cases (independent oracles), and against each
other through the binding on random messages, random corruptions and random key files.
"""

import hashlib
import hmac
import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sanitizers import reported, sanitizer_flags

from live import handshake as H
from live import protocol as P
from rtcore import ffi, lib

ROOT = Path(__file__).resolve().parent.parent
VECTORS = ROOT / "station" / "tests" / "proto_vectors.txt"
HANDSHAKE_VECTORS = ROOT / "station" / "tests" / "handshake_vectors.txt"
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
ALL = frozenset(P.KIND_NAMES)


def _vectors():
    rows = []
    for line in VECTORS.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        kind, session, seq, key, payload, datagram = line.split()
        rows.append((int(kind), int(session, 16), int(seq), bytes.fromhex(key), bytes.fromhex(payload),
                     bytes.fromhex(datagram)))
    return rows


def test_the_python_side_seals_every_shared_vector_byte_for_byte():
    rows = _vectors()
    assert len(rows) == 14 and {r[0] for r in rows} == set(P.KIND_NAMES)  # every kind is covered
    for kind, session, seq, key, payload, datagram in rows:
        msg = P.decode_payload(kind, payload)
        assert P.encode(msg) == (kind, payload)
        assert P.seal(msg, session, seq, key) == datagram
        # the layout, read with literal offsets, and the tag, computed by the standard library
        assert datagram[:4] == b"DT" + bytes([4, kind])
        assert struct.unpack_from("<IQQ", datagram, 4) == (len(payload), session, seq)
        assert datagram[24:-32] == payload
        assert datagram[-32:] == hmac.new(key, datagram[:-32], hashlib.sha256).digest()
        rx = P.Receiver(key, session, {kind})
        assert rx.open(datagram) == (seq, msg)


def test_the_field_layout_of_a_decision_is_the_documented_one():
    payload = P.encode(P.Decision(window=7, omega_target=0.5, proposed=0.75, skill=0.25, valid_until_tick=9000,
                                  filter_flags=1))[1]
    assert len(payload) == 48
    assert struct.unpack("<Q", payload[:8]) == (7,)
    assert struct.unpack("<ddd", payload[8:32]) == (0.5, 0.75, 0.25)
    assert struct.unpack("<QII", payload[32:48]) == (9000, 1, 0)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_the_c_unit_tests_of_the_protocol_build_warning_free_and_pass(tmp_path):
    exe = tmp_path / "test_proto"
    subprocess.run(["gcc", *STRICT, "-I", str(ROOT / "station/include"), str(ROOT / "station/src/dualtrain_proto.c"),
                    str(ROOT / "station/tests/test_proto.c"), "-o", str(exe)], check=True, capture_output=True)
    res = subprocess.run([str(exe), str(VECTORS), str(HANDSHAKE_VECTORS)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.startswith("ok ") and int(res.stdout.split()[1]) > 2000


def _c_seal(kind, session, seq, key, payload):
    buf = ffi.new(f"uint8_t[{lib.DT_PROTO_MAX_DATAGRAM}]")
    n = lib.dt_proto_seal(buf, lib.DT_PROTO_MAX_DATAGRAM, kind, session, seq, payload, len(payload), key)
    return bytes(ffi.buffer(buf, n))


def _c_open(datagram, key, session, kinds, replay):
    hdr = ffi.new("dt_proto_header *")
    p = ffi.new("const uint8_t **")
    mask = sum(1 << k for k in kinds)
    return lib.dt_proto_open(datagram, len(datagram), key, session, mask, replay, hdr, p)


finite = st.floats(-1e3, 1e3, allow_nan=False)
vec = st.tuples(finite, finite, finite)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
samples = st.builds(P.Sample, finite, vec, vec, vec, st.floats(0, 1), u32, u32)
nonce = st.binary(min_size=32, max_size=32)
messages = st.one_of(
    st.builds(P.Hello, st.floats(1e-4, 1e-2), st.integers(1, 10**6), st.integers(0, 1), st.floats(1e-4, 0.1),
              st.floats(0, 1), st.floats(0.01, 10), st.integers(1, 10), nonce=nonce),
    st.builds(P.Challenge, nonce, nonce, u64, st.binary(min_size=16, max_size=16)),
    st.builds(P.Refuse, st.integers(1, 2), st.text(max_size=60), nonce),
    st.builds(P.Telemetry, u64, st.lists(samples, min_size=1, max_size=10).map(tuple)),
    st.builds(P.Decision, u64, st.floats(0, 1), st.floats(0, 1), st.floats(0, 1), u64, st.integers(0, 1)),
    st.builds(P.Ack, u64, u64, st.integers(0, 2)),
    st.builds(P.Bye, u64, u64, st.floats(0, 1), st.integers(0, 3), u32),
)


@settings(max_examples=150, deadline=None)
@given(messages, u64, st.integers(1, P.SEQ_JUMP), st.binary(min_size=32, max_size=32))
def test_c_and_python_seal_and_decode_every_message_alike(msg, session, seq, key):
    kind, payload = P.encode(msg)
    datagram = P.seal(msg, session, seq, key)
    assert _c_seal(kind, session, seq, key, payload) == datagram
    replay = ffi.new("dt_proto_replay *")
    assert _c_open(datagram, key, session, {kind}, replay) == lib.DT_PROTO_OK
    assert replay.highest == seq


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 13), st.data())
def test_c_and_python_drop_every_corruption_for_the_same_reason(which, data):
    kind, session, seq, key, payload, datagram = _vectors()[which]
    how = data.draw(st.sampled_from(["flip", "truncate", "extend", "key", "session", "kind"]))
    buf, k, s, kinds = bytearray(datagram), key, session, {kind}
    if how == "flip":
        i = data.draw(st.integers(0, len(buf) - 1))
        buf[i] ^= 1 << data.draw(st.integers(0, 7))
    elif how == "truncate":
        del buf[data.draw(st.integers(0, len(buf) - 1)):]
    elif how == "extend":
        buf += data.draw(st.binary(min_size=1, max_size=40))
    elif how == "key":
        k = data.draw(st.binary(min_size=32, max_size=32).filter(lambda x: x != key))
    elif how == "session":
        s = session ^ data.draw(st.integers(1, 2**64 - 1))
    else:
        kinds = ALL - {kind}
    rx = P.Receiver(k, s, kinds)
    with pytest.raises(P.Dropped) as exc:
        rx.open(bytes(buf))
    code = _c_open(bytes(buf), k, s, kinds, ffi.new("dt_proto_replay *"))
    assert code != lib.DT_PROTO_OK and P.DROP_REASONS[code - 1] == exc.value.reason
    assert rx.highest == 0 and rx.accepted == 0 and sum(rx.dropped.values()) == 1


def test_a_forged_highest_sequence_number_cannot_deny_the_real_sender():
    key, session = bytes(range(32)), 99
    rx = P.Receiver(key, session, {P.DECISION})
    msg = P.Decision(1, 0.5, 0.5, 0.5, 2000)
    with pytest.raises(P.Dropped, match="forged"):
        rx.open(P.seal(msg, session, 2**64 - 1, bytes(32)))  # the right format under another key
    assert rx.open(P.seal(msg, session, 1, key))[0] == 1  # the real sender's first datagram is still taken
    with pytest.raises(P.Dropped, match="replayed"):
        rx.open(P.seal(msg, session, 1, key))
    with pytest.raises(P.Dropped, match="unexpected"):  # a station's own telemetry reflected back at it
        rx.open(P.seal(P.Telemetry(0, (P.Sample(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 0, 0),)), session, 2,
                       key))
    assert rx.accepted == 1 and rx.dropped["forged"] == 1 and rx.dropped["replayed"] == 1


def test_key_files_are_owner_only_and_never_replaced_silently(tmp_path):
    path = P.write_key(tmp_path / "session.key")
    assert path.stat().st_mode & 0o777 == 0o600
    key = P.read_key(path)
    assert len(key) == 32
    with pytest.raises(P.KeyFileError, match="exists"):
        P.write_key(path)
    assert P.read_key(P.write_key(path, bytes(32), force=True)) == bytes(32)
    path.chmod(0o644)
    with pytest.raises(P.KeyFileError, match="group or others"):
        P.read_key(path)
    short = tmp_path / "short.key"
    short.write_text("abcd\n")
    short.chmod(0o600)
    with pytest.raises(P.KeyFileError, match="64 hex digits"):
        P.read_key(short)
    with pytest.raises(P.KeyFileError, match="cannot read"):
        P.read_key(tmp_path / "missing.key")


def test_dualtrain_keygen_writes_an_owner_only_key_and_never_replaces_one(tmp_path, capsys):
    from dualtrain.cli import main

    path = tmp_path / "station.key"
    assert main(["keygen", str(path)]) == 0
    assert path.stat().st_mode & 0o777 == 0o600 and len(P.read_key(path)) == 32
    before = path.read_text()
    assert main(["keygen", str(path)]) == 2 and path.read_text() == before
    assert "exists; use --force" in capsys.readouterr().err
    assert main(["keygen", str(path), "--force"]) == 0 and path.read_text() != before


# -- protocol 4: HKDF, the handshake's keys, the sequence jump, one key-file grammar -----------------------------

def test_hkdf_matches_rfc_5869_test_cases_1_and_3():
    prk = H.hkdf_extract(bytes(range(13)), bytes([0x0B] * 22))
    assert prk.hex() == "077709362c2e32df0ddc3f0dc47bba6390b6c73bb50f9c3122ec844ad7c2b3e5"
    assert H.hkdf_expand(prk, bytes(range(0xF0, 0xFA)), 42).hex() == (
        "3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007208d5b887185865")
    prk = H.hkdf_extract(b"", bytes([0x0B] * 22))
    assert H.hkdf_expand(prk, b"", 42).hex() == (
        "8da4e775a563c18f715f802a063c5a31b8a11f5c5ee1879ec3454e5f3c738d2d9d201395faa4b61a96c8")


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=100), st.binary(max_size=100), st.binary(max_size=128), st.integers(1, 200))
def test_c_and_python_hkdf_agree_on_any_input(salt, ikm, info, length):
    prk = ffi.new("uint8_t[32]")
    lib.dt_hkdf_extract(salt, len(salt), ikm, len(ikm), prk)
    assert bytes(prk) == H.hkdf_extract(salt, ikm)
    out = ffi.new(f"uint8_t[{length}]")
    assert lib.dt_hkdf_expand(prk, info, len(info), out, length) == 0
    assert bytes(out) == H.hkdf_expand(bytes(prk), info, length)


def test_the_handshake_keys_match_the_shared_vectors_and_no_two_roles_share_a_key():
    v = dict(line.split() for line in HANDSHAKE_VECTORS.read_text().splitlines() if not line.startswith("#"))
    key = bytes.fromhex(v["key"])
    hs = H.handshake_keys(key)
    up, down = H.session_keys(key, bytes.fromhex(v["hello_payload"]), bytes.fromhex(v["challenge_payload"]))
    assert (hs.hello.hex(), hs.challenge.hex(), up.hex(), down.hex()) == (v["hello_key"], v["challenge_key"], v["up"],
                                                                          v["down"])
    assert len({key, hs.hello, hs.challenge, up, down}) == 5
    # independently: the transcript's hash as HKDF's salt, by the standard library alone
    prk = hmac.new(hashlib.sha256(bytes.fromhex(v["hello_payload"] + v["challenge_payload"])).digest(), key,
                   hashlib.sha256).digest()
    assert hmac.new(prk, b"session station to server\x01", hashlib.sha256).digest() == up


def test_an_authentic_datagram_far_ahead_cannot_end_a_session_for_good():
    # finding: an authentic datagram with sequence 2^64 − 1 ended a session for good
    key, session = bytes(range(32)), 5
    rx = P.Receiver(key, session, {P.ACK})
    ack = P.Ack(1, 1, 0)
    assert rx.open(P.seal(ack, session, 10, key))[0] == 10
    for far in (2**64 - 1, 10 + P.SEQ_JUMP + 1):
        with pytest.raises(P.Dropped, match="replayed"):
            rx.open(P.seal(ack, session, far, key))
    assert rx.highest == 10 and rx.open(P.seal(ack, session, 11, key))[0] == 11


KEY_TEXT = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF"
KEY_FILES = {  # text → accepted; the C reader took the first three, Python the fourth, before protocol 4
    "0x" + KEY_TEXT[2:]: False, "-1+1" + KEY_TEXT[4:]: False, KEY_TEXT + "\n" + "junk after byte 79" * 3: False,
    " ".join(KEY_TEXT[i:i + 2] for i in range(0, 64, 2)): False, KEY_TEXT + " ": False, KEY_TEXT + "\n\n": False,
    KEY_TEXT[:63]: False, KEY_TEXT + "0": False, "\ufeff" + KEY_TEXT: False, "": False,
    KEY_TEXT: True, KEY_TEXT + "\n": True, KEY_TEXT + "\r\n": True, KEY_TEXT.lower(): True,
}


def _c_parse_key(text: bytes):
    key = ffi.new("uint8_t[32]")
    return bytes(key) if lib.dt_proto_parse_key(text, len(text), key) else None


def test_the_c_and_python_key_file_readers_accept_exactly_the_same_files(tmp_path):
    # finding: the C and Python key-file readers accepted different files
    for text, ok in KEY_FILES.items():
        raw = text.encode("utf-8")
        assert (_c_parse_key(raw) is not None) == ok == (P.parse_key(raw) is not None), repr(text)
        assert _c_parse_key(raw) == P.parse_key(raw)
        path = tmp_path / "k.key"
        path.write_bytes(raw)
        path.chmod(0o600)
        if ok:
            assert P.read_key(path) == bytes.fromhex(KEY_TEXT)
        else:
            with pytest.raises(P.KeyFileError, match="64 hex digits"):
                P.read_key(path)
    assert len(KEY_FILES) == 14


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=70), st.builds(lambda s, t: s + t, st.text("0123456789abcdefABCDEF", min_size=60,
                                                                                   max_size=66).map(str.encode),
                                                    st.sampled_from([b"", b"\n", b"\r\n", b" ", b"\r", b"x"]))))
def test_c_and_python_parse_any_key_file_text_alike(text):
    assert _c_parse_key(text) == P.parse_key(text)


def test_a_fifo_as_the_key_file_is_refused_at_once(tmp_path):
    import os

    fifo = tmp_path / "k.key"
    os.mkfifo(fifo, 0o600)
    with pytest.raises(P.KeyFileError, match="not a regular file"):
        P.read_key(fifo)


def test_the_protocol_unit_tests_and_fuzzer_run_clean_under_the_sanitizers(tmp_path):
    # every vector, every drop, HKDF, the key grammar, and 26 000 fuzzed datagrams, under ASan and UBSan
    flags = sanitizer_flags(tmp_path)
    exe = tmp_path / "test_proto_asan"
    subprocess.run(["gcc", *STRICT, *flags, "-I", str(ROOT / "station/include"),
                    str(ROOT / "station/src/dualtrain_proto.c"), str(ROOT / "station/tests/test_proto.c"), "-o",
                    str(exe)], check=True, capture_output=True)
    res = subprocess.run([str(exe), str(VECTORS), str(HANDSHAKE_VECTORS)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0 and not reported(res.stderr), res.stderr
    assert int(res.stdout.split()[1]) > 25_000
