import os
import sys
from pathlib import Path

# the loopback harness (station and server under faults) lives in bench/, beside the benchmarks that use it too
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the command line runs (dualtrain/__init__.py); the test
# workers inherit it (a BLAS thread spinning in one worker starves the other: 242 s → 213 s for the suite)
