"""Error hierarchy. Every error a user can cause is a QuadlogError with an exit code.

The CLI prints ``str(err)`` as one line on stderr and exits with ``err.exit_code``; ``--debug``
shows the traceback. Messages are built from fields so that callers never format them by hand.

Exit codes (documented in the README and ``quadlog --help``):
    0  ok
    1  a check failed (regression, verdict)
    2  unreadable input or bad usage (damaged log, missing topic, bad config key, ...)
"""

from __future__ import annotations

from pathlib import Path

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2


class QuadlogError(Exception):
    """Root of quadlog's errors. ``exit_code`` is what the CLI exits with."""

    exit_code: int = EXIT_BAD_INPUT

    def __init__(self, message: str, *, path: str | Path | None = None) -> None:
        self.path = str(path) if path is not None else None
        self.detail = message
        super().__init__(self._format())

    def _format(self) -> str:
        if self.path:
            return f"{self.path}: {self.detail}"
        return self.detail


class ConfigError(QuadlogError):
    """A config file has an unknown key, a wrong type or a value out of range."""

    def __init__(
        self, message: str, *, path: str | Path | None = None, key: str | None = None
    ) -> None:
        self.key = key
        if key:
            message = f"[{key}] {message}" if not message.startswith("[") else message
        super().__init__(message, path=path)


class LogReadError(QuadlogError):
    """A log cannot be read (damaged, empty, unsupported). ``recovered`` counts messages kept."""

    def __init__(
        self, message: str, *, path: str | Path | None = None, recovered: int | None = None
    ) -> None:
        self.recovered = recovered
        if recovered is not None:
            message = f"{message} ({recovered} messages recovered before the damage)"
        super().__init__(message, path=path)


class MissingTopicError(QuadlogError):
    """A role needed for the requested job has no topic in the log."""


class UsageError(QuadlogError):
    """Bad command-line usage that Typer cannot detect by itself."""


class CheckFailed(QuadlogError):
    """A check (regression, verdict) failed. Not an input problem: exit code 1."""

    exit_code = EXIT_CHECK_FAILED


class DataLoss(str):
    """A warning that says data the flight recorded is not in what was read: a file cut short,
    a damaged chunk skipped by ``--recover``, messages recovered only up to a damage, storage
    files missing, a stream that ends before the flight does. A ``str`` (it is a warning line
    like any other, in every warnings list), told apart by its type: ``replay -q`` still prints
    these on stderr, summary.json lists them in ``data_loss``, and a batch row whose summary
    has any is "partial" with the first as its reason."""

    __slots__ = ()


def data_loss(warnings: list[str]) -> list[str]:
    """The data-loss lines among ``warnings`` (as plain strings)."""
    return [str(w) for w in warnings if isinstance(w, DataLoss)]


def lost_to_damage(message: str, warnings: list[str]) -> str:
    """``message`` (something the job needs is missing) with the damage said, when the log was
    read only in part (a DataLoss among ``warnings``): what is missing was then not in the part
    read, "lost to the damage", rather than "not in the log"."""
    lost = data_loss(warnings)
    if not lost:
        return message
    return (f"{message}; the log is damaged and was read only in part ({lost[0]}): what is "
            "missing may be lost to the damage")

