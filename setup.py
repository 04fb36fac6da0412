"""The compiled kernels (ditree_envs/_ckernels.c). Everything else is in pyproject.toml.

The extension is optional: where it cannot be built (no C compiler), the install goes on and
ditree_envs.kernels runs the numba versions of the same kernels instead.
"""

import hashlib
from pathlib import Path

from setuptools import Extension, setup

SOURCE = "ditree_envs/_ckernels.c"
# the hash of the source the module was built from: kernels.py compares it with the source on
# disk and falls back to numba (with a warning) when an edited source was not rebuilt
SOURCE_HASH = hashlib.sha256((Path(__file__).parent / SOURCE).read_bytes()).hexdigest()[:16]

setup(ext_modules=[Extension(
    "ditree_envs._ckernels", [SOURCE], optional=True,
    define_macros=[("DITREE_SOURCE_HASH", f'"{SOURCE_HASH}"')],
    extra_compile_args=["-O2", "-ffp-contract=off"],
)])
