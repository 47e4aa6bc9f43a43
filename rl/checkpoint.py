"""Agent checkpoints: a DDPG agent's safetensors file, checked before anything is built from it.

A checkpoint is a safetensors file: an 8-byte header length, a JSON header (the tensors' names,
dtypes, shapes and byte ranges, and string metadata), then the raw tensor bytes.  Loading never
executes code and refuses a bad file before any network is allocated:

1. the header is read on its own and bounded (:data:`MAX_HEADER_BYTES`);
2. the metadata must name this format and a version this code reads; the agent's configuration is
   validated (layer widths at most ``MAX_LAYER_WIDTH``, at most ``MAX_LAYERS`` layers, sizes at most
   :data:`MAX_DIM`), so a header that asks for a huge network is refused from its few bytes;
3. the tensors listed must be exactly those that configuration implies, float32, with the implied
   shapes, and together fill the rest of the file;
4. only then are the tensors read, their SHA-256 (``tensors_sha256``, written by :func:`save_checkpoint`)
   checked, and every value checked finite.

Format version 2 carries the digest.  A version-1 file (without it) is read only when asked to
(``allow_unverified=True``, ``--allow-unverified`` on the command line): its version number is one byte of
its header, so a reader that took it silently would let anyone switch the integrity check off.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import torch

__all__ = ["FORMAT_VERSION", "READS_VERSIONS", "MAX_HEADER_BYTES", "MAX_DIM", "CheckpointError", "tensor_shapes",
           "tensors_digest", "read_header", "save_checkpoint", "load_checkpoint"]

FORMAT_VERSION = 2
"""The version :func:`save_checkpoint` writes (2: with the tensors' SHA-256)."""
READS_VERSIONS = ("1", "2")
"""The versions :func:`load_checkpoint` reads."""
MAX_HEADER_BYTES = 1 << 20
"""Largest safetensors header read (bytes); a dualtrain checkpoint's is about 2 KB."""
MAX_DIM = 64
"""Largest observation or action size of a checkpoint."""
_META_KEYS = ("format", "format_version", "config", "obs_dim", "act_dim", "learn_steps", "tensors_sha256")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used (corrupt, wrong format, or mismatched)."""


def tensor_shapes(obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> dict[str, tuple[int, ...]]:
    """The tensors' names and shapes of an agent (actor, critic and their targets), without building it."""
    out: dict[str, tuple[int, ...]] = {}
    for prefix, inp, last in (("actor", obs_dim, act_dim), ("critic", obs_dim + act_dim, 1),
                              ("actor_target", obs_dim, act_dim), ("critic_target", obs_dim + act_dim, 1)):
        widths = [*hidden, last]
        for k, h in enumerate(widths):
            out[f"{prefix}.net.{2 * k}.weight"] = (h, inp)
            out[f"{prefix}.net.{2 * k}.bias"] = (h,)
            inp = h
    return out


def tensors_digest(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 (hex) over the tensors in name order: each name, shape and raw little-endian bytes."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(name.encode())
        h.update(json.dumps(list(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def read_header(path: Path) -> tuple[dict[str, str], dict[str, dict]]:
    """The metadata and the tensor entries of a safetensors file, reading only its bounded header."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(8)
            if len(head) < 8:
                raise CheckpointError(f"{path}: not a readable safetensors checkpoint (file of {size} bytes)")
            (n,) = struct.unpack("<Q", head)
            if n > MAX_HEADER_BYTES or 8 + n > size:
                raise CheckpointError(f"{path}: not a readable safetensors checkpoint (header of {n} bytes in a "
                                      f"file of {size}; at most {MAX_HEADER_BYTES})")
            raw = fh.read(n)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint ({exc.strerror or exc})") from None
    try:
        header = json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint (header nested too deep)") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint (header: {exc})") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint (header is not an object)")
    meta = header.pop("__metadata__", None) or {}
    if not isinstance(meta, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise CheckpointError(f"{path}: checkpoint metadata must map strings to strings")
    for name, entry in header.items():
        if not (isinstance(entry, dict) and _naturals(entry.get("shape"), None, 2**31)
                and _naturals(entry.get("data_offsets"), 2, size)):
            raise CheckpointError(f"{path}: not a readable safetensors checkpoint (entry {name!r}: its shape and "
                                  f"data_offsets must be lists of non-negative integers within the file)")
    return meta, header


def _naturals(value, count: int | None, bound: int) -> bool:
    """Whether ``value`` is a list (of ``count`` items) of integers in [0, bound] (no bools, floats or nulls)."""
    return (isinstance(value, list) and (count is None or len(value) == count) and len(value) <= 8
            and all(type(v) is int and 0 <= v <= bound for v in value))


def _check_layout(path: Path, entries: dict[str, dict], expected: dict[str, tuple[int, ...]]) -> None:
    if set(entries) != set(expected):
        missing = sorted(set(expected) - set(entries))[:3]
        extra = sorted(set(entries) - set(expected))[:3]
        raise CheckpointError(f"{path}: tensors do not match the config (missing {missing}, unexpected {extra})")
    for name, shape in expected.items():
        e = entries[name]
        if tuple(e["shape"]) != shape:
            raise CheckpointError(f"{path}: tensor {name} has shape {tuple(e['shape'])}, expected {shape}")
        if e.get("dtype") != "F32":
            raise CheckpointError(f"{path}: tensor {name} has dtype {e.get('dtype')!r}, expected float32 (F32)")


def save_checkpoint(agent, path: str | Path, metadata: dict[str, str] | None = None, *,
                    overwrite: bool = False) -> Path:
    """Write an agent's weights, configuration and metadata (with the tensors' SHA-256), atomically."""
    from safetensors.torch import save_file

    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    tensors = agent.state_tensors()
    meta = {"format": "dualtrain-ddpg", "format_version": str(FORMAT_VERSION), "config": agent.config.to_json(),
            "obs_dim": str(agent.obs_dim), "act_dim": str(agent.act_dim), "learn_steps": str(agent.learn_steps),
            "tensors_sha256": tensors_digest(tensors)}
    meta.update({k: str(v) for k, v in {**agent.metadata, **(metadata or {})}.items() if k not in _META_KEYS})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)
    return path


def load_checkpoint(cls, path: str | Path, device: str | None = None, *, allow_unverified: bool = False):
    """Load a checkpoint written by :func:`save_checkpoint` into a new ``cls`` (:class:`rl.ddpg.DDPG`, whose
    ``config_class`` reads the stored configuration); a version-1 file (no SHA-256 to check) only with
    ``allow_unverified``."""
    from dataclasses import replace

    from safetensors import SafetensorError
    from safetensors.torch import load_file

    config_class = cls.config_class  # the agent's own configuration type: this module imports no agent
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a checkpoint file (a directory or a device)")
    meta, entries = read_header(path)
    if meta.get("format") != "dualtrain-ddpg":
        raise CheckpointError(f"{path}: not a dualtrain DDPG checkpoint (format {meta.get('format')!r})")
    version = meta.get("format_version")
    if version not in READS_VERSIONS:
        raise CheckpointError(f"{path}: checkpoint format version {version!r}, this dualtrain reads "
                              f"{', '.join(READS_VERSIONS)}")
    if version == "1" and not allow_unverified:
        raise CheckpointError(f"{path}: a format-1 checkpoint carries no SHA-256 of its tensors, so its integrity "
                              "cannot be checked; read it only if you trust the file (--allow-unverified)")
    if version != "1" and not (isinstance(meta.get("tensors_sha256"), str) and len(meta["tensors_sha256"]) == 64):
        raise CheckpointError(f"{path}: a format-{version} checkpoint must carry its tensors' SHA-256")
    try:
        config = config_class.from_json(meta["config"])
        obs_dim, act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
    except (KeyError, ValueError, TypeError, OverflowError, RecursionError) as exc:
        raise CheckpointError(f"{path}: checkpoint metadata is incomplete or invalid ({exc})") from None
    if not (1 <= obs_dim <= MAX_DIM and 1 <= act_dim <= MAX_DIM):
        raise CheckpointError(f"{path}: obs_dim and act_dim must lie in [1, {MAX_DIM}], got {obs_dim}, {act_dim}")
    expected = tensor_shapes(obs_dim, act_dim, config.hidden)
    _check_layout(path, entries, expected)
    need = 4 * sum(int(torch.Size(s).numel()) for s in expected.values())
    ends = [int(e["data_offsets"][1]) for e in entries.values()]
    if max(ends, default=0) != need:
        raise CheckpointError(f"{path}: the tensors' byte ranges end at {max(ends, default=0)}, expected {need}")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint ({exc})") from None
    if version != "1" and tensors_digest(tensors) != meta.get("tensors_sha256"):
        raise CheckpointError(f"{path}: the tensors' SHA-256 does not match the checkpoint's (the file is corrupt)")
    for k, v in tensors.items():
        if not torch.isfinite(v).all():
            raise CheckpointError(f"{path}: tensor {k} holds non-finite values")
    if device is not None:
        config = replace(config, device=device)
    agent = cls(obs_dim, act_dim, config)
    agent.load_state_tensors(tensors)
    agent.learn_steps = int(meta.get("learn_steps", "0")) if meta.get("learn_steps", "0").isdigit() else 0
    agent.metadata = {k: v for k, v in meta.items() if k not in _META_KEYS}
    return agent
