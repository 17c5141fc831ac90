"""BLAS threads: the replay's numpy / scipy calls run with single-threaded OpenBLAS.

Measured on the 2-core machine shared by other jobs (load 5-6): one ``a @ b`` of two
12001-float arrays took 20-30 ms with OpenBLAS's default thread pool (it splits a dot product
of more than ~10 000 elements over its threads, and waits for threads the other jobs keep off
the cores) and 6 us with one thread; a 60 s replay's summary makes a few hundred such calls
(Pearson correlations, least-squares fits, Welch spectra), so a logged replay took 2.7 s with
the pool and 1.0 s without. The arrays of this package are at most a few columns wide: no call
here is large enough for threads to pay.

:func:`single_threaded` sets every OpenBLAS loaded in the process (numpy's and scipy's own
copy, found in ``/proc/self/maps``; Linux only, elsewhere a no-op) to one thread for the
block and restores the previous counts after it. It is what ``threadpoolctl`` does, without the
dependency.
"""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Iterator
from typing import Any

# (set, get) symbol names of the OpenBLAS builds numpy and scipy ship (scipy-openblas, 64- and
# 32-bit integer interfaces) and of a plain OpenBLAS
_NAMES = (("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
          ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
          ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
          ("openblas_set_num_threads", "openblas_get_num_threads"))

_found: dict[str, tuple[Any, Any] | None] = {}


def _loaded_openblas() -> list[tuple[Any, Any]]:
    """(set, get) of each OpenBLAS library mapped into this process."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            paths = {ln.split(None, 5)[5].strip() for ln in f
                     if "openblas" in ln.lower() and len(ln.split(None, 5)) == 6}
    except OSError:  # not Linux
        return []
    out = []
    for p in sorted(paths):
        if p not in _found:
            _found[p] = None
            try:
                lib = ctypes.CDLL(p)
            except OSError:
                continue
            for set_name, get_name in _NAMES:
                if hasattr(lib, set_name) and hasattr(lib, get_name):
                    setter, getter = getattr(lib, set_name), getattr(lib, get_name)
                    setter.restype, getter.restype = None, ctypes.c_int
                    setter.argtypes, getter.argtypes = [ctypes.c_int], []
                    _found[p] = (setter, getter)
                    break
        pair = _found[p]
        if pair is not None:
            out.append(pair)
    return out


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """One OpenBLAS thread for the block (numpy's and scipy's libraries; scipy.linalg is
    imported first so that its copy is loaded and set too)."""
    try:
        import scipy.linalg  # noqa: F401 - loads scipy's OpenBLAS, used by the summary
    except ImportError:  # pragma: no cover - scipy is a dependency
        pass
    libs = _loaded_openblas()
    before = []
    for setter, getter in libs:
        try:
            before.append((setter, int(getter())))
            setter(1)
        except Exception:  # noqa: BLE001 - an unexpected build: leave it as it is  # pragma: no cover
            continue
    try:
        yield
    finally:
        for setter, n in before:
            setter(n)
