"""Several trained agents deployed as one policy: the median of their proposals.

One DDPG agent trained over a distribution of trainees is one draw of a noisy process: across seeds the
same recipe lands a few hundredths either side of ω* on a different case each time.  Where the seeds'
errors are not the same, the median of their proposals is nearer than most of them, and one seed that
learnt a corner badly is outvoted.  Every member takes the same observation; the ensemble is an
``AuthorityPolicy`` (observation → ω̂ ∈ [0, 1]) with the members' ``obs_dim``.

On disk an ensemble is a folder: each member's checkpoint (``member_0.safetensors``, …, each verified by
its own SHA-256 as :meth:`rl.DDPG.load` does) and ``ensemble.json``, which names them and holds each
file's SHA-256.  Loading reads the manifest (bounded), refuses a member that is a link, is not named as a
member, or whose bytes do not match, and only then builds networks; nothing in it is executed.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import tempfile
from pathlib import Path

import numpy as np

from .checkpoint import CheckpointError

__all__ = ["MedianEnsemble", "ENSEMBLE_MANIFEST", "MAX_MEMBERS"]

ENSEMBLE_MANIFEST = "ensemble.json"
"""The manifest's file name inside an ensemble's folder."""

_MEMBER = re.compile(r"member_[0-9]{1,2}\.safetensors")
_MANIFEST_MAX = 64 * 1024  # bytes
_MEMBER_MAX = 256 << 20  # bytes: a member far larger than any Table I network is refused unread
MAX_MEMBERS = 64
"""The most members an ensemble's manifest may name."""
_FORMAT = "dualtrain-ensemble"


def _member_index(name: str) -> int:
    """N of a member's file name ``member_N.safetensors``."""
    return int(name[len("member_") : -len(".safetensors")])


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _read_file(path: Path, cap: int) -> bytes:
    """The bytes of a regular file opened without following a link, at most ``cap`` of them (else refused): one
    open, so what is checked is what is read."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    except OSError as exc:  # ELOOP: the name is a link
        raise CheckpointError(f"{path}: cannot be read without following a link ({exc.strerror or exc})") from None
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            raise CheckpointError(f"{path}: not a regular file")
        data = fh.read(cap + 1)
    if len(data) > cap:
        raise CheckpointError(f"{path}: larger than {cap} bytes")
    return data


class MedianEnsemble:
    """The median of several policies' actions ω̂.

    Parameters
    ----------
    members : sequence of policies
        Trained agents (:class:`rl.DDPG` or their numpy policies), all taking the same observation.
    """

    def __init__(self, members) -> None:
        self.members = list(members)
        if not self.members:
            raise ValueError("an ensemble needs at least one member")
        dims = {int(getattr(m, "obs_dim", 3)) for m in self.members}
        if len(dims) != 1:
            raise ValueError(f"an ensemble's members must take the same observation, got obs_dim {sorted(dims)}")
        self.obs_dim = dims.pop()

    def __len__(self) -> int:
        return len(self.members)

    def __call__(self, obs: np.ndarray) -> float:
        """The median of the members' ω̂ for ``obs`` (of an even count, the mean of the middle two)."""
        a = np.array([float(m(obs)) for m in self.members])
        return float(min(max(np.median(a), 0.0), 1.0))

    def numpy_policy(self) -> MedianEnsemble:
        """The ensemble of the members' numpy policies (the live path's)."""
        return MedianEnsemble([m.numpy_policy() if hasattr(m, "numpy_policy") else m for m in self.members])

    def save(self, folder: str | Path, metadata: dict[str, str] | None = None, *, overwrite: bool = False,
             member_metadata: list[dict[str, str]] | None = None) -> Path:
        """Write each member's checkpoint and the manifest into ``folder``; an existing ensemble is kept unless
        ``overwrite``.  ``member_metadata``: what each member's own checkpoint records besides ``metadata`` (its
        seed, its kept episode), one per member in order."""
        if len(self.members) > MAX_MEMBERS:
            raise ValueError(f"an ensemble saves at most {MAX_MEMBERS} members, got {len(self.members)}")
        out = Path(folder)
        manifest = out / ENSEMBLE_MANIFEST
        if manifest.exists() and not overwrite:
            raise FileExistsError(f"{manifest} exists (overwrite=True, --force on the command line, replaces it)")
        own = list(member_metadata) if member_metadata is not None else [{}] * len(self.members)
        if len(own) != len(self.members):
            raise ValueError(f"member_metadata names {len(own)} members, the ensemble has {len(self.members)}")
        out.mkdir(parents=True, exist_ok=True)
        files = {}
        for i, (m, mine) in enumerate(zip(self.members, own)):
            path = m.save(out / f"member_{i}.safetensors", {**(metadata or {}), **mine}, overwrite=True)
            files[path.name] = _sha256(path)
        manifest.write_text(json.dumps({"format": _FORMAT, "format_version": 1, "members": files,
                                        "obs_dim": self.obs_dim, "metadata": metadata or {}}, indent=1))
        return out

    @property
    def metadata(self) -> dict[str, str]:
        """The first member's checkpoint metadata (its rig, trainee and seed: the members share the rig)."""
        return dict(getattr(self.members[0], "metadata", {}) or {})

    @classmethod
    def load(cls, folder: str | Path, *, allow_unverified: bool = False) -> MedianEnsemble:
        """The ensemble saved in ``folder`` (each member a :class:`rl.DDPG`); a bad manifest or member is refused
        (:class:`~rl.checkpoint.CheckpointError`) before any network is built.

        Each file is opened once, without following a link, and read to a bound; a member's bytes are hashed
        and then loaded from a private copy of those same bytes, so a file swapped after the check is not read.
        """
        from .ddpg import DDPG

        root = Path(folder)
        manifest = root / ENSEMBLE_MANIFEST
        if not root.is_dir():
            raise CheckpointError(f"{root}: not an ensemble folder")
        raw = _read_file(manifest, _MANIFEST_MAX)
        try:
            meta = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
            raise CheckpointError(f"{manifest}: not JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != _FORMAT:
            raise CheckpointError(f"{manifest}: not a {_FORMAT} manifest")
        members = meta.get("members")
        if not isinstance(members, dict) or not 1 <= len(members) <= MAX_MEMBERS:
            raise CheckpointError(f"{manifest}: 'members' must map 1 to {MAX_MEMBERS} member files to their SHA-256")
        verified = []
        for name in members:
            if not (isinstance(name, str) and _MEMBER.fullmatch(name)):
                raise CheckpointError(f"{manifest}: {name!r} is not a member's name (member_N.safetensors)")
        for name, digest in sorted(members.items(), key=lambda kv: _member_index(kv[0])):  # member_2 before member_10
            data = _read_file(root / name, _MEMBER_MAX)
            if hashlib.sha256(data).hexdigest() != digest:
                raise CheckpointError(f"{root / name}: its bytes do not match the manifest's SHA-256")
            verified.append((name, data))
        with tempfile.TemporaryDirectory(prefix="dualtrain-ensemble-") as tmp:  # private (0700): the bytes checked
            agents = []
            for name, data in verified:
                copy = Path(tmp) / name
                copy.write_bytes(data)
                try:
                    agents.append(DDPG.load(copy, allow_unverified=allow_unverified))
                except CheckpointError as exc:
                    raise CheckpointError(str(exc).replace(str(copy), str(root / name))) from None
        ens = cls(agents)
        if "obs_dim" in meta and meta["obs_dim"] != ens.obs_dim:
            raise CheckpointError(f"{manifest}: obs_dim {meta['obs_dim']!r}, its members take {ens.obs_dim}")
        return ens
