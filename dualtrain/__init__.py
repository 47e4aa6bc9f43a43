"""The application layer of dualtrain: the ``dualtrain`` command line, over every package below it."""

import os
from importlib.metadata import PackageNotFoundError, version

# numpy's and scipy's OpenBLAS start a thread per core that spins after each matrix product. Here the products are
# small and the parallelism is processes (workers, test workers, the selection), which those spinning threads
# starve: on 2 cores they doubled the CPU the trainees' generation took for no less wall time. So the application
# runs BLAS on one thread unless told otherwise (set OPENBLAS_NUM_THREADS yourself to choose); the processes it
# starts on this machine inherit it (a Ray cluster started elsewhere keeps its own environment). It acts where numpy
# is not loaded yet: the command line, python -m dualtrain, a program that imports dualtrain first.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

try:
    __version__ = version("dualtrain")
except PackageNotFoundError:  # a source tree that was not installed
    __version__ = "unknown"

__all__ = ["__version__"]
