"""File-backed arrays for the replay's input streams, so that memory stays flat in the log's length.

The replay reads its scalar streams (IMU, commands, estimate, truth: ~0.1 MB per second of
flight) in one pass, then walks them in time order. Held on the heap they made the process grow
with the log. A :class:`Spill` hands out numpy arrays that live in memory-mapped files instead:
the arrays behave as ordinary ones (same bytes, same results), and :meth:`Spill.release` drops
their pages from the process's resident set. A page touched again is read back from the page
cache (or the disk), so releasing is only ever a hint: no result depends on when it is called.
The reader releases as it fills the arrays, the replay loop after each block of steps, so what
is resident is what the current block uses.

The files are unlinked as soon as they are mapped: nothing is left behind, even if the process
is killed. Their blocks are reserved up front (``posix_fallocate``), so a full disk is an
OSError when an array is made (it then falls back to the heap, with a note), never a SIGBUS
when a page is first written. Platforms without ``posix_fallocate`` or ``madvise`` get heap
arrays: same results, no saving.
"""

from __future__ import annotations

import math
import mmap
import os
import tempfile
import threading
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

_CAN = hasattr(os, "posix_fallocate") and hasattr(mmap, "MADV_DONTNEED")

#: bytes written through :meth:`Spill.touch` between two automatic releases
RELEASE_EVERY = 4 << 20


#: every Spill alive, for :func:`release_all` (replays may run in threads: dask workers)
_LIVE: weakref.WeakSet[Spill] = weakref.WeakSet()
_LIVE_LOCK = threading.Lock()


def release_all() -> None:
    """:meth:`Spill.release` on every Spill alive (quadlog._heap.trim_heap calls it)."""
    with _LIVE_LOCK:
        spills = list(_LIVE)
    for sp in spills:
        sp.release()


def allocator(spill: Spill | None) -> Callable[..., np.ndarray]:
    """``spill.empty``, or ``np.empty`` without a Spill: ``alloc(shape, dtype)``."""
    return np.empty if spill is None else spill.empty


class Spill:
    """A source of file-backed arrays in ``directory`` (made if missing).

    ``note`` is set (one line) when an array had to come from the heap instead (no space, a
    file system without shared mappings); the arrays are then ordinary ones."""

    def __init__(self, directory: str | Path, release_every: int = RELEASE_EVERY) -> None:
        with _LIVE_LOCK:
            _LIVE.add(self)
        self._lock = threading.Lock()
        self.dir = Path(directory)
        self.release_every = int(release_every)
        self.note: str | None = None
        self._maps: list[weakref.ref[mmap.mmap]] = []
        self._pending = 0
        self._made_dir = False
        self.n_files = 0

    def empty(self, shape: int | tuple[int, ...], dtype: Any = np.float64) -> np.ndarray:
        """An uninitialised array (zeros in practice), file-backed when possible."""
        shape = (shape,) if isinstance(shape, int) else tuple(int(s) for s in shape)
        dt = np.dtype(dtype)
        count = math.prod(shape)
        nbytes = count * dt.itemsize
        if nbytes == 0 or not _CAN or dt.hasobject:
            return np.empty(shape, dtype=dt)
        try:
            if not self.dir.is_dir():
                self.dir.mkdir(parents=True)
                self._made_dir = True
            fd, path = tempfile.mkstemp(prefix=".quadlog-spill-", dir=self.dir)
            try:
                os.unlink(path)
                os.posix_fallocate(fd, 0, nbytes)
                mm = mmap.mmap(fd, nbytes)
            finally:
                os.close(fd)
        except (OSError, ValueError) as err:
            if self.note is None:
                self.note = (f"cannot map files in {self.dir} ({err}): the replay's streams "
                             "and traces are kept in memory instead")
            return np.empty(shape, dtype=dt)
        with self._lock:
            self._maps.append(weakref.ref(mm))
            self.n_files += 1
        return np.frombuffer(mm, dtype=dt, count=count).reshape(shape)

    def touch(self, nbytes: int) -> None:
        """Say that ``nbytes`` were written or read; releases every ``release_every`` bytes."""
        self._pending += int(nbytes)
        if self._pending >= self.release_every:
            self.release()

    def release(self) -> None:
        """Drop every array's pages from the resident set (their contents stay in the files)."""
        with self._lock:
            self._pending = 0
            live = []
            for ref in self._maps:
                mm = ref()
                if mm is None:
                    continue
                try:
                    mm.madvise(mmap.MADV_DONTNEED)
                except (ValueError, OSError):  # closed meanwhile
                    continue
                live.append(ref)
            self._maps = live

    def discard_dir(self) -> None:
        """Remove the directory if this Spill made it and it is still empty (a replay that
        failed before writing anything leaves no empty output folder behind)."""
        if self._made_dir:
            try:
                self.dir.rmdir()
            except OSError:  # not empty (or gone): leave it
                pass
            self._made_dir = False

    @property
    def n_live(self) -> int:
        """Mapped files still referenced by an array."""
        with self._lock:
            return sum(1 for ref in self._maps if ref() is not None)
