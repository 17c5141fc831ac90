"""The compiler of the hot loops (numba, nopython mode) and where its machine code is cached.

Import this module only where compiled code is needed: importing it imports numba (about
0.3 s), so the CLI's start-up (``quadlog --help``) and the light commands never do.

* :func:`jit` compiles a function (``numba.njit``: nopython mode, ``cache=True``, no fast-math:
  the compiled floats are the interpreter's, same operations in the same order; the "numpy"
  error model: a float division by zero gives inf or nan as in C, not an exception).
* :func:`jitable` marks a plain function as callable from compiled code (``register_jitable``,
  without the C / CPython wrappers a function called from Python needs) while Python callers
  keep calling the plain function: the laws of quadlog.controllers are written once, as such
  functions, and compiled inside the loops that call them.

Cache: compiled code is kept in the user's cache folder (``$XDG_CACHE_HOME/quadlog/numba`` or
``~/.cache/quadlog/numba``; an install may be read-only), or under ``NUMBA_CACHE_DIR`` when it
is set (the tests point it at a temporary folder), in a sub-folder named by a hash of
quadlog's sources and the numba version. numba keys a cached function by its own file only;
the loops here compile in functions of other files (the laws), so any change of quadlog's
sources must start a fresh folder. Worker processes share the folder.

The first call of a loop not yet in the cache compiles it (seconds); :func:`compiling_notice`
tells the user once per process.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

_PKG = Path(__file__).resolve().parent


def _source_hash(pkg: Path = _PKG) -> str:
    """A short hash of every source file under ``pkg`` (names and bytes)."""
    h = hashlib.sha1()
    for p in sorted(pkg.rglob("*.py")):
        h.update(str(p.relative_to(pkg)).encode())
        try:
            h.update(p.read_bytes())
        except OSError:
            pass
    return h.hexdigest()[:16]


SOURCE_HASH = _source_hash()


def cache_root() -> Path:
    """The folder the compiled code is cached in (before the per-source sub-folder)."""
    env = os.environ.get("QUADLOG_NUMBA_BASE") or os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "quadlog" / "numba"


def _setup_cache() -> Path:
    root = cache_root()
    # the base stays known to worker processes started later (they see the same folder)
    os.environ.setdefault("QUADLOG_NUMBA_BASE", str(root))
    from importlib.metadata import PackageNotFoundError, version

    try:
        nv = version("numba")
    except PackageNotFoundError:  # pragma: no cover - numba is a dependency
        nv = "unknown"
    d = root / f"{SOURCE_HASH}-numba{nv}"
    os.environ["NUMBA_CACHE_DIR"] = str(d)
    return d


CACHE_DIR = _setup_cache()

import numba  # noqa: E402  (after NUMBA_CACHE_DIR is set: numba reads it at import)
import numpy as np  # noqa: E402
from numba.extending import overload, register_jitable  # noqa: E402


@overload(math.cbrt)
def _cbrt(x):  # untyped: numba matches the implementation's signature
    """math.cbrt in compiled code: numba's np.cbrt is libm's cbrt, the function CPython's
    math.cbrt calls (bit-identical; numpy's own np.cbrt is not)."""
    return lambda x: np.cbrt(x)


def jit(fn: F) -> F:
    """``fn`` compiled in nopython mode, cached (see the module docstring)."""
    return cast(F, numba.njit(fn, cache=True, nogil=True, error_model="numpy",
                              fastmath=False))


#: how the laws compile inside the loops: the loops' error model (as :func:`jit`), and no C
#: or CPython wrapper (only compiled code calls them; Python calls the plain function), which
#: numba otherwise builds and optimises for each law and signature (49 of them in the
#: stack's step). Measured on the stack's loop, cold cache, 2 cores at load ~10, twice each:
#: 6.3 / 6.3 s -> 5.4 / 5.2 s CPU to compile, the same floats (the final state to the bit)
#: and the same step time.
_JITABLE_OPTS: dict[str, Any] = dict(no_cfunc_wrapper=True, no_cpython_wrapper=True,
                                     error_model="numpy")


def jitable(fn: F) -> F:
    """``fn`` itself, also callable from compiled code (compiled inline into its callers)."""
    register_jitable(**_JITABLE_OPTS)(fn)
    return fn


_noticed = False
#: set by :func:`notices_off` (per thread): the caller says itself which entry points it runs
_quiet: ContextVar[bool] = ContextVar("quadlog_jit_quiet", default=False)


@contextmanager
def notices_off() -> Iterator[None]:
    """No :func:`compiling_notice` inside the block (this thread): for objects built by a
    caller that runs other entry points than theirs (the what-if's re-flight builds a
    ControllerStack and a QuadPlant but flies quadlog.whatif.loop.run) and announces those."""
    tok = _quiet.set(True)
    try:
        yield
    finally:
        _quiet.reset(tok)


def compiling_notice(*dispatchers: Any) -> None:
    """Say once per process, on stderr, that a first run compiles, when one of ``dispatchers``
    (compiled functions) has no machine code yet in this process and none in the cache."""
    global _noticed
    if _noticed or _quiet.get():
        return
    for d in dispatchers:
        # a plain function (NUMBA_DISABLE_JIT=1, or a test's stand-in) compiles nothing
        if not hasattr(d, "signatures") or d.signatures:
            continue
        try:
            cached = _has_index(d)
        except Exception:  # pragma: no cover - numba internals moved: say it, harmless
            cached = False
        if not cached:
            _noticed = True
            print("quadlog: compiling the simulation core (once; cached in "
                  f"{CACHE_DIR})...", file=sys.stderr, flush=True)
            return


def _has_index(d: Any) -> bool:
    """Whether the cache folder holds an index file for dispatcher ``d``."""
    return bool(Path(d._cache._cache_file._index_path).is_file())
