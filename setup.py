"""Compiled parts of optosphere; everything else is in pyproject.toml.

setuptools builds the C extensions with the system's C compiler (the only system
requirement): no binding generator, no extra build dependency.
"""

from setuptools import Extension, setup

C_FLAGS = ["-std=c99", "-O2"]

setup(
    ext_modules=[
        Extension("optosphere._fastio", ["src/optosphere/_fastio.c"], extra_compile_args=C_FLAGS),
    ]
)
