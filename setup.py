"""Build of the compiled extensions' bindings (everything else is in pyproject.toml): the real-time core and the
fused learning step."""

from setuptools import setup

setup(cffi_modules=["station/build_core.py:ffibuilder", "kernels/build_learn.py:ffibuilder"])
