"""Compiled parts of optosphere (everything else is in pyproject.toml).

- ``optosphere._core`` compiles the firmware library's own sources, csrc/optosphere.c,
  together with the CPython glue src/optosphere/_core.c: one implementation for the
  instrument and for Python.
- ``optosphere.io._fastio`` parses and formats numeric CSV (the package's file path, not
  firmware).
- ``optosphere.io._link`` compiles the link protocol's encoder and decoder, csrc/osp_link.c
  (the code firmware links), with its glue src/optosphere/io/_link.c: a module of its own
  because the link belongs to io/ and needs nothing of the estimator core.

Both use only CPython's stable ABI and the buffer protocol, so the build needs nothing but
a C compiler (no NumPy headers, no Cython/pybind11), and one compiled module serves every
CPython >= 3.11.  Why: docs/c-core.md.
"""

import os

from setuptools import Extension, setup

LIMITED_API = ("Py_LIMITED_API", "0x030B0000")

setup(
    ext_modules=[
        Extension(
            "optosphere._core",
            sources=["src/optosphere/_core.c", "csrc/optosphere.c", "csrc/osp_monitor.c", "csrc/osp_batch.c"],
            include_dirs=["csrc"],
            depends=["csrc/optosphere.h", "csrc/osp_monitor.h", "csrc/osp_internal.h", "csrc/osp_batch.h"],
            # 32 sensors: the most the 32-bit pattern mask takes (firmware builds default to 16);
            # window tests of up to 256 rows (firmware default 64); 256 cached test patterns (default
            # 8): with readings missing, the window's pattern changes every few rows among a few
            # hundred (8 sensors, 1 % missing: 128 slots set up a pattern in ~4 % of rows, 256 in 0.2 %).
            define_macros=[("OSP_MAX_SENSORS", "32"), ("OSP_MONITOR_MAX_WINDOW", "256"), ("OSP_MONITOR_CACHE", "256"),
                           LIMITED_API],
            # The binding runs batches on several cores with POSIX threads (not on Windows).
            extra_link_args=[] if os.name == "nt" else ["-pthread"],
            py_limited_api=True,
        ),
        Extension(
            "optosphere.io._link",
            sources=["src/optosphere/io/_link.c", "csrc/osp_link.c"],
            include_dirs=["csrc"],
            depends=["csrc/osp_link.h"],
            define_macros=[LIMITED_API],
            extra_compile_args=["-std=c99"],
            py_limited_api=True,
        ),
        Extension(
            "optosphere.io._fastio",
            sources=["src/optosphere/io/_fastio.c"],
            define_macros=[LIMITED_API],
            extra_compile_args=["-std=c99"],
            py_limited_api=True,
        ),
    ],
    options={"bdist_wheel": {"py_limited_api": "cp311"}},
)
