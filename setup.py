"""Build of the compiled real-time core's binding (everything else is in pyproject.toml)."""

from setuptools import setup

setup(cffi_modules=["station/build_core.py:ffibuilder"])
