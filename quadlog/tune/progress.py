"""The progress bar of ``quadlog tune``: trials done of the budget, re-flights flown, and the
best feasible objective so far (rich, on stderr; nothing when disabled)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class TuneProgress:
    def __init__(self, n_trials: int, enabled: bool, label: str = "tune") -> None:
        self.n_trials = n_trials
        self.enabled = enabled
        self.label = label
        self.flown = 0
        self.failed = 0
        self._bar: Any = None
        self._tid: Any = None
        self._best = "no feasible trial yet"

    def __enter__(self) -> TuneProgress:
        if self.enabled and self.n_trials:
            from quadlog.executor import open_task_bar

            self._bar, self._tid = open_task_bar(self.label, self.n_trials, self._note())
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def _note(self) -> str:
        from rich.markup import escape

        fail = f", [red]{self.failed} failed[/]" if self.failed else ""
        return f"{self.flown} re-flights{fail}; best feasible: {escape(self._best)}"

    def expect(self, n_tasks: int) -> None:
        """A round of ``n_tasks`` re-flights starts."""

    def advance(self, res: Any) -> None:
        """One re-flight done (the executor calls it)."""
        self.flown += 1
        if getattr(res, "status", "ok") != "ok":
            self.failed += 1
        if self._bar is not None:
            self._bar.update(self._tid, note=self._note())

    def trials_done(self, trials: Sequence[Any]) -> None:
        from quadlog.tune.search import best_trial

        b = best_trial(trials)
        if b is not None:
            self._best = f"{b.objective:.4g} (trial {b.number})"
        if self._bar is not None:
            self._bar.update(self._tid, completed=min(len(trials), self.n_trials),
                             note=self._note())
