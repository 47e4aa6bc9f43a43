"""cffi (API mode) build of the fused learning step's binding, the extension module ``_dualtrain_learn``.

Run by ``pip install -e .`` (``setup.py``'s ``cffi_modules``), beside the real-time core's binding; the
declarations are read from the step's own header.  The extension carries a hash of its sources, which
:mod:`rl.fused` checks at import.
"""

import hashlib
import pathlib
import re

from cffi import FFI

HERE = pathlib.Path(__file__).resolve().parent
HEADER = HERE / "dualtrain_learn.h"
SOURCE = HERE / "dualtrain_learn.c"
LANES = HERE / "dualtrain_learn_lanes.inc"  # included by the source, once per vector width
# the real-time core's flags (station/build_core.py); cffi's generated wrapper is compiled with them too, so
# -Werror is left to tests/test_fused.py, which compiles the step alone as strict C99
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-ffp-contract=off"]


def source_hash() -> str:
    """SHA-256 of the header, the source and its lanes template (what the compiled extension was built from)."""
    h = hashlib.sha256()
    for p in (HEADER, SOURCE, LANES):
        h.update(p.read_bytes())
    return h.hexdigest()


def _cdef() -> str:
    """The header's declarations without comments, preprocessor lines and C++ guards, for cffi's parser."""
    text = re.sub(r"/\*.*?\*/", "", HEADER.read_text(), flags=re.S)
    lines = []
    for line in text.splitlines():
        s = line.strip()
        m = re.match(r"#define\s+(DT_LEARN_\w+)\s+(\d+)\s*$", s)
        if m:
            lines.append(f"#define {m.group(1)} {m.group(2)}")
        elif not (s.startswith("#") or s in ('extern "C" {', "}")):
            lines.append(line)
    return "\n".join(lines) + "\nconst char *dt_learn_source_hash(void);\n"


ffibuilder = FFI()
ffibuilder.cdef(_cdef())
ffibuilder.set_source(
    "_dualtrain_learn",
    '#include "dualtrain_learn.h"\n'
    f'const char *dt_learn_source_hash(void) {{ return "{source_hash()}"; }}\n',
    sources=[str(SOURCE.relative_to(HERE.parent))],
    include_dirs=[str(HERE.relative_to(HERE.parent))],
    extra_compile_args=CFLAGS,
    libraries=["m"],
)

if __name__ == "__main__":
    ffibuilder.compile(verbose=True)
