"""The search space of ``quadlog tune``: SPACE.toml, parsed and checked before any flight flies.

    [space]
    "controller.kp" = { low = 0.4, high = 1.6 }
    "controller.alpha" = { low = 1.0, high = 20.0, log = true }
    "controller.cbf" = { choices = [true, false] }

Each entry names one config key as ``section.key`` and is either a range (``low`` < ``high``,
``log = true`` samples it on a log scale and needs ``low > 0``; an integer key gives an
integer range) or a list of ``choices`` (at least one, no repeats). Only the controller's
parameters ([controller]) are searched: the re-flight flies the reconstructed vehicle, so a
[vehicle] key would change the plant, not the controller. Each bound and each choice must be
a valid value of its key on its own (the config's documented range); a combination the
config rejects (a cross-check between keys) is an infeasible trial with the reason.

The keys of the requirements (what the verdicts judge against: :func:`requirement_keys`) are
refused unless ``search_requirements``: tuning them would move the goalposts.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, get_type_hints

from quadlog.config import Config, _base_type, _coerce, read_toml
from quadlog.errors import ConfigError

#: the sections whose keys a space may name
SEARCHED_SECTIONS = ("controller",)
#: the keys an entry of [space] may have
ENTRY_KEYS = ("low", "high", "log", "choices")


@dataclass(frozen=True)
class Param:
    """One searched key: a range [low, high] (``log``: log-uniform; ``integer``) or choices."""

    key: str  # "section.key"
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: tuple[Any, ...] | None = None

    @property
    def section(self) -> str:
        return self.key.split(".", 1)[0]

    @property
    def name(self) -> str:
        return self.key.split(".", 1)[1]

    def to_dict(self) -> dict[str, Any]:
        if self.choices is not None:
            return {"key": self.key, "choices": list(self.choices)}
        return {"key": self.key, "low": self.low, "high": self.high, "log": self.log,
                "integer": self.integer}

    def contains(self, v: Any) -> bool:
        if self.choices is not None:
            return v in self.choices
        assert self.low is not None and self.high is not None
        return isinstance(v, (int, float)) and self.low <= v <= self.high


@dataclass(frozen=True)
class Space:
    params: tuple[Param, ...]
    source: str = "<space>"

    @property
    def keys(self) -> list[str]:
        return [p.key for p in self.params]

    def overrides(self, values: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
        """``{"controller.kp": 1.2}`` -> ``{"controller": {"kp": 1.2}}`` (config overrides)."""
        out: dict[str, dict[str, Any]] = {}
        for p in self.params:
            out.setdefault(p.section, {})[p.name] = values[p.key]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "params": [p.to_dict() for p in self.params]}


def requirement_keys() -> set[str]:
    """The keys of what the verdicts judge against (the requirements): the keys of the
    config's [requirements] table (a config without one, older quadlog: the controller keys
    the verdicts then read their requirement from, gamma of (40) and the bounds of (20))."""
    sec = get_type_hints(Config).get("requirements")
    if sec is not None:
        return {f"requirements.{f.name}" for f in fields(sec)}
    return {"controller.gamma", "controller.eta_dot_bound", "controller.eta_err0_bound"}


def _field_meta(section: str, key: str, path: str, spec_key: str) -> tuple[Any, Any]:
    """(the key's base type, its validation metadata), ConfigError when unknown."""
    sec_types = {f.name: f.type for f in fields(Config) if not f.metadata.get("internal")}
    if section not in sec_types:
        close = difflib.get_close_matches(section, list(sec_types), n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"[space] {spec_key!r}: unknown section {section!r}{hint}", path=path)
    cls = get_type_hints(Config)[section]
    fmap = {f.name: f for f in fields(cls)}
    if key not in fmap:
        close = difflib.get_close_matches(key, list(fmap), n=1, cutoff=0.6)
        hint = f" (did you mean '{section}.{close[0]}'?)" if close else ""
        raise ConfigError(f"[space] {spec_key!r}: unknown key{hint}", path=path)
    return _base_type(get_type_hints(cls)[key]), fmap[key].metadata


def parse_space(data: Mapping[str, Any], path: str = "<space>", *,
                search_requirements: bool = False) -> Space:
    """A :class:`Space` from the parsed TOML (module docstring); ConfigError (exit 2) naming
    the file and the entry on anything wrong."""
    extra = [k for k in data if k != "space"]
    if extra:
        raise ConfigError(f"unknown table or key {extra[0]!r}: a space file has one table, "
                          "[space]", path=path)
    sp = data.get("space")
    if not isinstance(sp, Mapping) or not sp:
        raise ConfigError("no [space] table, or an empty one: name at least one key to search, "
                          'e.g. "controller.kp" = { low = 0.4, high = 1.6 }', path=path)
    req = requirement_keys()
    allowed = SEARCHED_SECTIONS + (("requirements",) if search_requirements else ())
    params: list[Param] = []
    for spec_key, entry in sp.items():
        section, dot, key = str(spec_key).partition(".")
        if not dot or not key or "." in key:
            raise ConfigError(f"[space] {spec_key!r}: a key is named section.key, e.g. "
                              "\"controller.kp\"", path=path)
        typ, meta = _field_meta(section, key, path, spec_key)
        if spec_key in req and not search_requirements:
            raise ConfigError(f"[space] {spec_key!r} is a requirement (what the verdicts judge "
                              "against), not a gain: searching it moves the goalposts; pass "
                              "--search-requirements to search it anyway", path=path)
        if section not in allowed and spec_key not in req:
            raise ConfigError(f"[space] {spec_key!r}: only the controller's parameters "
                              "([controller]) are searched (the re-flight flies the "
                              "reconstructed vehicle)", path=path)
        if not isinstance(entry, Mapping):
            raise ConfigError(f"[space] {spec_key!r} must be a table: {{ low = .., high = .. }}"
                              " or { choices = [..] }", path=path)
        bad = [k for k in entry if k not in ENTRY_KEYS]
        if bad:
            close = difflib.get_close_matches(str(bad[0]), ENTRY_KEYS, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"[space] {spec_key!r}: unknown field {bad[0]!r}{hint}; allowed: "
                              f"{', '.join(ENTRY_KEYS)}", path=path)
        params.append(_param(str(spec_key), entry, typ, meta, path))
    return Space(tuple(params), path)


def _param(spec_key: str, entry: Mapping[str, Any], typ: Any, meta: Mapping[str, Any],
           path: str) -> Param:
    def err(what: str) -> ConfigError:
        return ConfigError(f"[space] {spec_key!r}: {what}", path=path)

    def valid(v: Any, what: str) -> Any:
        try:
            return _coerce(v, typ, meta, spec_key, path)
        except ConfigError as e:
            raise err(f"{what} {e.detail.removeprefix(f'[{spec_key}] ')}") from None

    if "choices" in entry:
        if set(entry) - {"choices"}:
            raise err("give either choices or low/high, not both")
        ch = entry["choices"]
        if not isinstance(ch, list) or not ch:
            raise err("choices must be a non-empty list")
        vals = tuple(valid(v, f"choice {v!r}:") for v in ch)
        if len(set(map(repr, vals))) != len(vals):
            raise err(f"choices repeat a value: {list(ch)}")
        return Param(spec_key, choices=vals)
    if "low" not in entry or "high" not in entry:
        raise err("a range needs both low and high (or give choices = [...])")
    if typ not in (int, float) or meta.get("shape"):
        raise err(f"a range needs a number key; this key takes {typ.__name__} values: give "
                  "choices = [...]")
    lo = valid(entry["low"], "low")
    hi = valid(entry["high"], "high")
    if not hi > lo:
        raise err(f"empty or reversed range: low = {entry['low']!r} must be below high = "
                  f"{entry['high']!r}")
    log = entry.get("log", False)
    if not isinstance(log, bool):
        raise err(f"log must be true or false, got {log!r}")
    if log and not lo > 0:
        raise err("a log-scaled range needs low > 0")
    return Param(spec_key, float(lo) if typ is float else lo,
                 float(hi) if typ is float else hi, log, typ is int)


def load_space(path: str | Path, *, search_requirements: bool = False) -> Space:
    """Read and check SPACE.toml (module docstring); ConfigError (exit 2) naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("no such space file", path=p)
    return parse_space(read_toml(p), str(p), search_requirements=search_requirements)


def unit_to_value(p: Param, u: float) -> Any:
    """The value of ``p`` at ``u`` in [0, 1] (differential evolution's continuous
    coordinates: uniform, or log-uniform, over the range; choices by equal shares)."""
    u = min(max(float(u), 0.0), 1.0)
    if p.choices is not None:
        return p.choices[min(int(u * len(p.choices)), len(p.choices) - 1)]
    assert p.low is not None and p.high is not None
    if p.log:
        v = math.exp(math.log(p.low) + u * (math.log(p.high) - math.log(p.low)))
    else:
        v = p.low + u * (p.high - p.low)
    return int(round(v)) if p.integer else v
