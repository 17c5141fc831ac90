"""The process's memory: giving freed heap memory back to the OS (glibc only; a no-op
elsewhere), and pausing the cyclic garbage collector over a hot loop."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator
from typing import Any


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Pause Python's cyclic garbage collector for the block (as it was before, after it).

    A closed-loop run builds one list of floats per step and keeps them all: each few hundred
    new containers start a collection, and the full ones walk every live object, the rows
    kept so far included. On a 60 s re-flight (12001 steps at 200 Hz) that was 0.3 s of
    1.4 s. Memory does not grow from the pause: reference counting frees everything the
    loop drops; only reference cycles wait for the collector, which runs again after the
    block (the loops under it create none that matter: the controller, the plant and the
    traces hold plain floats, lists and tuples)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _libc_trim() -> Any:
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc (macOS, Windows, musl): nothing to do
        return None


_TRIM = _libc_trim()


def trim_heap() -> None:
    """Give the heap's free pages back to the OS (glibc ``malloc_trim``, as dask's workers
    do), and drop the pages of file-backed arrays (quadlog._spill) from the resident set.

    The replay's segments, row groups and report columns are arrays of ~32-200 kB, below or
    near glibc's mmap threshold, so they come from the main heap; interleaved with Python
    objects that outlive them they leave it fragmented, and the process's resident memory
    would grow with the log's length although what is alive does not."""
    from quadlog import _spill

    _spill.release_all()
    if _TRIM is not None:
        _TRIM(0)
