"""The application layer of dualtrain: the ``dualtrain`` command line, over every package below it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dualtrain")
except PackageNotFoundError:  # a source tree that was not installed
    __version__ = "unknown"

__all__ = ["__version__"]
