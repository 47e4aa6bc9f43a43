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
           HERE / "include" / "dualtrain_skill.h"]
SOURCES = [HERE / "src" / "dualtrain_rt.c", HERE / "src" / "dualtrain_proto.c", HERE / "src" / "dualtrain_skill.c"]
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-ffp-contract=off"]


def source_hash() -> str:
    """SHA-256 of the header and sources (what the compiled extension was built from)."""
    h = hashlib.sha256()
    for p in [*HEADERS, *SOURCES]:
        h.update(p.read_bytes())
    return h.hexdigest()


def _cdef() -> str:
    """The headers' declarations, without preprocessor lines and C++ guards, for cffi's parser."""
    lines = []
    for header in HEADERS:
        text = re.sub(r"/\*.*?\*/", "", header.read_text(), flags=re.S)
        for line in text.splitlines():
            s = line.strip()
            m = re.match(r"#define\s+(DT_(?:RT|PROTO|SKILL)_\w+)\s+(\d+)u?\s*$", s)  # integer constants only
            if m:
                lines.append(f"#define {m.group(1)} {m.group(2)}")
            elif s.startswith("#") or s in ('extern "C" {', "}"):
                continue
            else:
                lines.append(line)
    return "\n".join(lines) + "\nconst char *dt_rt_source_hash(void);\n"


ffibuilder = FFI()
ffibuilder.cdef(_cdef())
ffibuilder.set_source(
    "_dualtrain_rt",
    '#include "dualtrain_rt.h"\n#include "dualtrain_proto.h"\n#include "dualtrain_skill.h"\n'
    f'const char *dt_rt_source_hash(void) {{ return "{source_hash()}"; }}\n',
    sources=[str(p.relative_to(HERE.parent)) for p in SOURCES],
    include_dirs=[str(HEADERS[0].parent.relative_to(HERE.parent))],
    extra_compile_args=CFLAGS,
    libraries=["m"],
)

if __name__ == "__main__":
    ffibuilder.compile(verbose=True)
