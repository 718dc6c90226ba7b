"""Run BLAS single-threaded while solving.

The solver's matrix products are many small GEMMs (31 × 31 × 341 and alike); OpenBLAS's
threading costs more than it gains at that size (measured 10x slower with 2 threads on
the 2-core target machine, more when the other core is busy). This sets the thread count
of the OpenBLAS that numpy loaded, through its own API, and restores it afterwards. When
that library cannot be found (another BLAS), nothing changes.
"""

from __future__ import annotations

import ctypes
import re
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache


@cache
def _openblas():
    try:
        with open("/proc/self/maps") as fh:
            maps = fh.read()
    except OSError:
        return None
    for path in sorted(set(re.findall(r"(/\S*openblas\S*\.so\S*)", maps))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("scipy_openblas_{}64_", "openblas_{}64_", "openblas_{}"):
            get, set_ = suffix.format("get_num_threads"), suffix.format("set_num_threads")
            if hasattr(lib, get) and hasattr(lib, set_):
                return getattr(lib, get), getattr(lib, set_)
    return None


@contextmanager
def blas_threads(n: int) -> Iterator[bool]:
    """Limit BLAS to ``n`` threads inside the block; yields whether that was possible."""
    import numpy  # noqa: F401 - make sure numpy's BLAS is loaded before looking for it

    api = _openblas()
    if api is None:
        yield False
        return
    get, set_ = api
    before = int(get())
    set_(int(n))
    try:
        yield True
    finally:
        set_(before)
