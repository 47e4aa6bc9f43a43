"""cffi (API mode) build of the fused learning step's binding, the extension module ``_dualtrain_learn``.

Run by ``pip install -e .`` (``setup.py``'s ``cffi_modules``), beside the real-time core's binding; the
declarations are read from the step's own header.  The extension carries a hash of its sources, which
:mod:`rl.fused` checks at import.
"""

import importlib.util
import pathlib

HERE = pathlib.Path(__file__).resolve().parent
HEADER = HERE / "dualtrain_learn.h"
SOURCE = HERE / "dualtrain_learn.c"
LANES = HERE / "dualtrain_learn_lanes.inc"  # included by the source, once per vector width

# the real-time core's builder makes this one too (its flags, its way of reading a header and hashing sources)
_spec = importlib.util.spec_from_file_location("_dualtrain_build_core", HERE.parent / "station" / "build_core.py")
_core = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_core)


def source_hash() -> str:
    """SHA-256 of the header, the source and its lanes template (what the compiled extension was built from)."""
    return _core.source_hash([HEADER, SOURCE, LANES])


ffibuilder = _core.make_builder("_dualtrain_learn", [HEADER], [SOURCE], r"DT_LEARN_\w+", "dt_learn_source_hash",
                                hashed=[HEADER, SOURCE, LANES])

if __name__ == "__main__":
    ffibuilder.compile(verbose=True)
