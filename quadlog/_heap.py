"""Giving freed heap memory back to the OS (glibc only; a no-op elsewhere)."""

from __future__ import annotations

from typing import Any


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
