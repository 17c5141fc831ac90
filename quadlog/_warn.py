"""The RuntimeWarning hook of the workers and the CLI, in a module of its own: the CLI
wraps every command in it, so it imports nothing heavy (quadlog.executor imports
multiprocessing and concurrent.futures, ~20 ms of every start-up)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def runtime_warnings_to(count: Callable[[str, str, int, int], None]) -> Iterator[None]:
    """Inside the block every RuntimeWarning (numpy's division by zero, invalid value,
    overflow) goes to ``count(message, filename, lineno, n)`` instead of stderr, ``n`` the
    occurrences it stands for (a worker's quadlog.executor.WorkerWarning carries its count);
    other warnings are shown as before. Used by the workers (quadlog.executor) and by the CLI,
    which prints each place once with its count."""
    import warnings

    orig = warnings.showwarning

    def show(message: Any, category: type[Warning], filename: str, lineno: int,
             file: Any = None, line: str | None = None) -> None:
        if not issubclass(category, RuntimeWarning):
            orig(message, category, filename, lineno, file, line)
            return
        count(str(message), str(filename), int(lineno), int(getattr(message, "count", 1)))

    with warnings.catch_warnings():
        warnings.simplefilter("always", RuntimeWarning)
        warnings.showwarning = show
        yield
