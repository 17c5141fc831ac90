"""Progress of every phase of a replay on stderr (rich): reading the log, detection (vision),
the control loop, and the outputs (traces, overlay, report, summary).

One transient rich display with a line per phase: a phase shows a bar when its size is known
(loop steps, frames to detect, overlay blocks) and a spinner otherwise (the single pass that
reads the streams), and its elapsed time once done. ``Phases(enabled=False)`` does nothing, so
the replay calls it unconditionally.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class Phases:
    """``with phases.phase("reading the log"): ...``; ``phases.start(name, total)`` /
    ``update(name, done)`` / ``done(name)`` for phases driven by callbacks."""

    def __init__(self, enabled: bool, label: str = "replay") -> None:
        self._p: Any = None
        self._tasks: dict[str, Any] = {}
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            SpinnerColumn,
            TextColumn,
            TimeElapsedColumn,
        )

        self._p = Progress(SpinnerColumn(), TextColumn(f"{label}: {{task.description}}"),
                           BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                           transient=True, console=Console(stderr=True))
        self._p.start()

    def start(self, name: str, total: int | None = None) -> None:
        if self._p is not None and name not in self._tasks:
            self._tasks[name] = self._p.add_task(name, total=total)

    def update(self, name: str, completed: int, total: int | None = None) -> None:
        self.start(name, total)
        if self._p is None:
            return
        kw = {"total": total} if total is not None else {}
        self._p.update(self._tasks[name], completed=completed, **kw)

    def done(self, name: str) -> None:
        if self._p is None or name not in self._tasks:
            return
        task = self._tasks[name]
        t = self._p.tasks[[x.id for x in self._p.tasks].index(task)]
        total = t.total if t.total is not None else 1
        self._p.update(task, total=total, completed=total)
        self._p.stop_task(task)

    @contextmanager
    def phase(self, name: str, total: int | None = None) -> Iterator[Phases]:
        self.start(name, total)
        try:
            yield self
        finally:
            self.done(name)

    def stop(self) -> None:
        if self._p is not None:
            self._p.stop()
            self._p = None
