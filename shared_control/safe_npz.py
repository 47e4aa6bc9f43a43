"""Reading an NPZ file with bounded memory: the zip directory and every array's header are checked first.

``numpy.load`` allocates each array from the shape its header declares before it reads a byte of the
data, and decompresses whatever the archive holds: a 2 MB zip bomb can take gigabytes.  Here every
member is checked before any data is read:

* its declared size, from the zip directory, is at most :data:`MAX_MEMBER_BYTES` and at most
  :data:`MAX_RATIO` times the whole file's size (float recordings compress by a few times, zeros by
  a thousand);
* its ``.npy`` header (read on its own) declares a plain dtype, no object arrays, and a data size that
  fits the member's declared size;
* its data is then read with a read bounded by that size (a member that decompresses to more than its
  header said is refused).

Nothing is unpickled.
"""

from __future__ import annotations

import math
import zipfile
import zlib
from pathlib import Path

import numpy as np
from numpy.lib import format as npy

__all__ = ["MAX_MEMBER_BYTES", "MAX_RATIO", "NpzError", "read_npz"]

MAX_MEMBER_BYTES = 1 << 30
"""Largest decompressed array of an NPZ file (1 GiB: about 45 hours of one console at 1 kHz)."""
MAX_RATIO = 200
"""Largest decompressed size of all members relative to the file's size."""
_SMALL = 1 << 20  # members this small pass the ratio test whatever the file's size


class NpzError(ValueError):
    """An NPZ file that cannot be read safely or is not what it claims."""


def _header(fh, name: str, source: str) -> tuple[tuple[int, ...], np.dtype]:
    try:
        version = npy.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = npy.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = npy.read_array_header_2_0(fh)
        else:
            raise ValueError(f"npy format version {version}")
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise NpzError(f"{source}: array {name!r} has no readable .npy header ({exc})") from None
    if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
        raise NpzError(f"{source}: array {name!r} has dtype {dtype}, which is not a plain number or string type")
    if fortran and len(shape) > 1:
        raise NpzError(f"{source}: array {name!r} is stored in Fortran order; save it C-ordered")
    return tuple(int(s) for s in shape), dtype


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of an NPZ file, each checked and read with bounded memory (see the module's text)."""
    path = Path(path)
    size = path.stat().st_size
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise NpzError(f"{path}: not a readable NPZ file ({exc})") from None
    with zf:
        infos = zf.infolist()
        total = sum(i.file_size for i in infos)
        if len(infos) > 64:
            raise NpzError(f"{path}: {len(infos)} members; a session file has at most a handful")
        for i in infos:
            if i.file_size > MAX_MEMBER_BYTES:
                raise NpzError(f"{path}: member {i.filename!r} decompresses to {i.file_size} bytes, more than the "
                               f"limit of {MAX_MEMBER_BYTES}")
        if total > _SMALL and total > MAX_RATIO * size:
            raise NpzError(f"{path}: decompresses to {total} bytes, {total / max(size, 1):.0f} times its size "
                           f"(at most {MAX_RATIO} times)")
        out = {}
        for i in infos:
            name = i.filename[:-4] if i.filename.endswith(".npy") else i.filename
            try:
                with zf.open(i) as fh:
                    shape, dtype = _header(fh, name, str(path))
                    count = math.prod(shape)
                    nbytes = count * dtype.itemsize
                    if nbytes > i.file_size:
                        raise NpzError(f"{path}: array {name!r} declares {nbytes} bytes of data in a member of "
                                       f"{i.file_size}")
                    data = fh.read(nbytes)
                    if len(data) != nbytes or fh.read(1):
                        raise NpzError(f"{path}: array {name!r} holds {'less' if len(data) < nbytes else 'more'} "
                                       "data than its header declares")
            except (zipfile.BadZipFile, zlib.error, OSError, EOFError, NotImplementedError) as exc:  # CRC, inflate
                raise NpzError(f"{path}: member {i.filename!r} is corrupt ({exc})") from None
            out[name] = np.frombuffer(data, dtype=dtype).reshape(shape).copy()
    return out
