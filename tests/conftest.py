import os
import sys
from pathlib import Path

# the loopback harness (station and server under faults) lives in bench/, beside the benchmarks that use it too
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

os.environ.setdefault("MPLBACKEND", "Agg")
