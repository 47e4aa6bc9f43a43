"""Checkpoints refused before anything is built: huge networks asked for by a few header bytes, bad sizes and
devices, a flipped byte (the tensors' SHA-256), a directory; and the header parser fed arbitrary bytes."""

import json
import struct
import subprocess
import sys

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rl.checkpoint import MAX_HEADER_BYTES, CheckpointError, read_header, tensor_shapes, tensors_digest
from rl.ddpg import DDPG, DDPGConfig


def _agent_file(tmp_path, name="a.safetensors"):
    return DDPG(3, 1, DDPGConfig(hidden=(8,))).save(tmp_path / name)


def _rewrite_meta(src, dst, **changes):
    """The same tensors under edited metadata (safetensors' own writer)."""
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    with safe_open(str(src), framework="pt") as fh:
        meta = dict(fh.metadata())
    meta.update(changes)
    save_file(load_file(str(src)), str(dst), metadata=meta)
    return dst


def test_the_shapes_implied_by_a_config_are_the_networks_own():
    agent = DDPG(3, 1, DDPGConfig(hidden=(5, 7)))
    got = {k: tuple(v.shape) for k, v in agent.state_tensors().items()}
    assert got == tensor_shapes(3, 1, (5, 7)) and len(got) == 4 * 3 * 2


def test_a_checkpoint_whose_header_asks_for_a_huge_network_is_refused_without_allocating_it(tmp_path):
    good = _agent_file(tmp_path)
    cfg = json.loads(DDPGConfig(hidden=(8,)).to_json())
    huge = _rewrite_meta(good, tmp_path / "huge.safetensors", config=json.dumps({**cfg, "hidden": [6000, 6000]}))
    code = ("import resource, sys\n"
            "resource.setrlimit(resource.RLIMIT_AS, (1 << 31, 1 << 31))\n"  # 2 GiB: torch itself fits, 1.7 GB more not
            "from rl.ddpg import DDPG, CheckpointError\n"
            f"try:\n    DDPG.load({str(huge)!r})\nexcept CheckpointError as e:\n    print('refused:', e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "refused:" in r.stdout and "hidden" in r.stdout, r.stderr[-2000:]


@pytest.mark.parametrize("change, words", [
    ({"hidden": [1e12]}, "hidden"), ({"hidden": [8] * 9}, "hidden"), ({"device": "bogus"}, "device"),
    ({"hidden": ["8"]}, "hidden"), ({"actor_lr": float("nan")}, "actor_lr"),
])
def test_bad_config_values_in_a_checkpoint_are_refused_naming_the_field(tmp_path, change, words):
    good = _agent_file(tmp_path)
    cfg = json.loads(DDPGConfig(hidden=(8,)).to_json())
    bad = _rewrite_meta(good, tmp_path / "bad.safetensors", config=json.dumps({**cfg, **change}))
    with pytest.raises(CheckpointError, match=words):
        DDPG.load(bad)


@pytest.mark.parametrize("obs_dim", ["-1", "0", "65", "x"])
def test_a_checkpoint_with_an_impossible_obs_dim_is_refused(tmp_path, obs_dim):
    bad = _rewrite_meta(_agent_file(tmp_path), tmp_path / "bad.safetensors", obs_dim=obs_dim)
    with pytest.raises(CheckpointError):
        DDPG.load(bad)


def test_a_flipped_weight_byte_is_refused_by_the_tensors_sha256(tmp_path):
    good = _agent_file(tmp_path)
    data = bytearray(good.read_bytes())
    data[-5] ^= 0x01  # inside the last tensor's bytes: still finite, still loadable by safetensors
    flipped = tmp_path / "flipped.safetensors"
    flipped.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        DDPG.load(flipped)
    assert DDPG.load(good).metadata == {}  # the intact file loads


def test_changing_the_format_version_byte_cannot_disable_the_sha256_check(tmp_path):
    # finding: changing one header byte ("format_version": "2" → "1") disabled the checkpoint's SHA-256 check
    good = _agent_file(tmp_path)
    raw = bytearray(good.read_bytes())
    at = raw.index(b'"format_version":"2"') + len(b'"format_version":"')
    raw[at] = ord("1")
    raw[-5] ^= 0x01  # and a weight changed: nothing would have caught it
    downgraded = tmp_path / "downgraded.safetensors"
    downgraded.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="allow-unverified"):
        DDPG.load(downgraded)
    a, b = DDPG.load(downgraded, allow_unverified=True), DDPG.load(good)  # read only when asked, as it is
    ta, tb = a.state_tensors(), b.state_tensors()
    assert sum(not torch.equal(ta[k], tb[k]) for k in tb) == 1  # the changed weight, taken as the file says
    no_digest = _rewrite_meta(good, tmp_path / "nodigest.safetensors", tensors_sha256="")
    with pytest.raises(CheckpointError, match="must carry its tensors' SHA-256"):
        DDPG.load(no_digest)


@pytest.mark.parametrize("offsets, why", [("null", "data_offsets: null"), ("[null, null]", "nulls"),
                                          ("[0, 1e400]", "1e400"), ("[0, 1.5]", "a float"), ("[0, -4]", "negative"),
                                          ("[0, 99999999999]", "beyond the file"), ("[true, 4]", "a bool")])
def test_malformed_tensor_entries_are_refused_in_one_line_never_a_traceback(tmp_path, offsets, why):
    # finding: data_offsets null (TypeError) and 1e400 (OverflowError) were tracebacks
    good = _agent_file(tmp_path)
    raw = good.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    name = next(k for k in header if k != "__metadata__")
    text = json.dumps(header).replace(json.dumps(header[name]["data_offsets"]), offsets, 1).encode()
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(struct.pack("<Q", len(text)) + text + raw[8 + n:])
    with pytest.raises(CheckpointError, match="data_offsets"):
        DDPG.load(bad)


def test_a_header_nested_too_deep_is_refused_in_one_line(tmp_path):
    # finding: deep JSON in the header was a RecursionError
    text = b"[" * 100_000 + b"]" * 100_000
    bad = tmp_path / "deep.safetensors"
    bad.write_bytes(struct.pack("<Q", len(text)) + text)
    with pytest.raises(CheckpointError, match="nested too deep|header"):
        DDPG.load(bad)


def test_a_directory_or_an_unreadable_file_is_a_clear_error(tmp_path):
    (tmp_path / "dir.safetensors").mkdir()
    with pytest.raises(CheckpointError, match="not a checkpoint file"):
        DDPG.load(tmp_path / "dir.safetensors")
    huge_header = tmp_path / "h.safetensors"
    huge_header.write_bytes(struct.pack("<Q", MAX_HEADER_BYTES + 1) + b"{}")
    with pytest.raises(CheckpointError, match="header"):
        DDPG.load(huge_header)


def test_the_digest_changes_with_any_value_name_or_shape():
    t = {"a": torch.zeros(2, 3), "b": torch.ones(4)}
    d = tensors_digest(t)
    assert tensors_digest({"a": torch.zeros(2, 3), "b": torch.ones(4)}) == d
    others = [{"a": torch.zeros(3, 2), "b": torch.ones(4)}, {"a": torch.zeros(2, 3), "c": torch.ones(4)},
              {"a": torch.zeros(2, 3), "b": torch.tensor([1.0, 1.0, 1.0, 1.0 + 2**-20])}]
    assert all(tensors_digest(o) != d for o in others)


_ENTRY = st.fixed_dictionaries({"dtype": st.sampled_from(["F32", "F64"]),
                                 "shape": st.lists(st.integers(0, 9), max_size=3),
                                 "data_offsets": st.lists(st.integers(0, 60), min_size=2, max_size=2)})
_HEADERS = st.dictionaries(st.text(st.characters(codec="ascii", exclude_characters='"\\'), min_size=1, max_size=6),
                           _ENTRY, max_size=4).map(lambda h: json.dumps(h).encode())


@settings(max_examples=150, deadline=None)
@given(_HEADERS, st.binary(max_size=60))
def test_a_well_formed_header_is_read_as_json_reads_it(tmp_path_factory, header, tail):
    """Headers built to be valid (entries within the file, metadata absent): the reader returns exactly the
    entries json parses from the same bytes."""
    path = tmp_path_factory.mktemp("ok") / "x.safetensors"
    path.write_bytes(struct.pack("<Q", len(header)) + header + tail + b"\0" * 60)
    meta, entries = read_header(path)
    assert meta == {} and entries == json.loads(header)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 400))
def test_fuzz_the_header_reader_returns_or_refuses_never_crashes(tmp_path_factory, blob, n):
    path = tmp_path_factory.mktemp("fz") / "x.safetensors"
    path.write_bytes(struct.pack("<Q", n) + blob)
    try:
        meta, entries = read_header(path)
    except CheckpointError:
        return
    # read back only what the bytes say: the header is the n bytes after the length, parsed here with json alone
    header = json.loads(blob[:n])
    assert n <= len(blob) and meta == header.get("__metadata__", {})
    assert set(entries) == set(header) - {"__metadata__"}


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_fuzz_mutated_checkpoints_load_intact_or_are_refused(tmp_path_factory, data):
    tmp = tmp_path_factory.mktemp("fz")
    good = _agent_file(tmp)
    raw = bytearray(good.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(len(raw) // 2, len(raw)))
    path = tmp / "m.safetensors"
    path.write_bytes(bytes(raw[:cut]))
    try:
        agent = DDPG.load(path)
    except CheckpointError:
        return
    ref = DDPG.load(good)  # what loads is the original, byte for byte in its tensors
    assert tensors_digest(agent.state_tensors()) == tensors_digest(ref.state_tensors())

