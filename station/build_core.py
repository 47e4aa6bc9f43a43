"""cffi (API mode) build of the real-time core's Python binding, the extension module ``_dualtrain_rt``.

Run by ``pip install -e .`` (``setup.py``'s ``cffi_modules``); the declarations are read from the
core's own header, so the binding and the C code cannot drift apart.  The extension carries a hash
of the core's sources, which :mod:`rtcore` checks at import.
"""

import hashlib
import pathlib
import re

from cffi import FFI

HERE = pathlib.Path(__file__).resolve().parent
HEADERS = [HERE / "include" / "dualtrain_rt.h", HERE / "include" / "dualtrain_proto.h",
           HERE / "include" / "dualtrain_skill.h", HERE / "include" / "dualtrain_signal.h"]
SOURCES = [HERE / "src" / "dualtrain_rt.c", HERE / "src" / "dualtrain_proto.c", HERE / "src" / "dualtrain_skill.c",
           HERE / "src" / "dualtrain_signal.c"]
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-ffp-contract=off"]


def source_hash(paths=None) -> str:
    """SHA-256 of the given sources, by default the core's header and sources (what the compiled extension was
    built from)."""
    h = hashlib.sha256()
    for p in paths or [*HEADERS, *SOURCES]:
        h.update(p.read_bytes())
    return h.hexdigest()


def cdef_of(headers, constants: str, hash_function: str) -> str:
    """The headers' declarations, without comments, preprocessor lines and C++ guards, for cffi's parser; the
    integer ``#define``s whose names match ``constants`` are kept, and ``hash_function`` is declared."""
    lines = []
    for header in headers:
        text = re.sub(r"/\*.*?\*/", "", header.read_text(), flags=re.S)
        for line in text.splitlines():
            s = line.strip()
            m = re.match(rf"#define\s+({constants})\s+(\d+)u?\s*$", s)  # integer constants only
            if m:
                lines.append(f"#define {m.group(1)} {m.group(2)}")
            elif s.startswith("#") or s in ('extern "C" {', "}"):
                continue
            else:
                lines.append(line)
    return "\n".join(lines) + f"\nconst char *{hash_function}(void);\n"


def make_builder(module: str, headers, sources, constants: str, hash_function: str, hashed=None) -> FFI:
    """The cffi builder of extension ``module`` from ``headers`` and ``sources`` (paths in the repository), with a
    function ``hash_function`` returning the SHA-256 of ``hashed`` (default: the headers and sources)."""
    root = HERE.parent
    ffi = FFI()
    ffi.cdef(cdef_of(headers, constants, hash_function))
    ffi.set_source(
        module,
        "".join(f'#include "{h.name}"\n' for h in headers)
        + f'const char *{hash_function}(void) {{ return "{source_hash(hashed or [*headers, *sources])}"; }}\n',
        sources=[str(p.relative_to(root)) for p in sources],
        include_dirs=sorted({str(h.parent.relative_to(root)) for h in headers}),
        extra_compile_args=CFLAGS,
        libraries=["m"],
    )
    return ffi


ffibuilder = make_builder("_dualtrain_rt", HEADERS, SOURCES, r"DT_(?:RT|PROTO|SKILL)_\w+", "dt_rt_source_hash")

if __name__ == "__main__":
    ffibuilder.compile(verbose=True)
