"""Configs as overlays: a base (the flown config, or the defaults) and files that change only the
keys they name, with where every key came from.

    from quadlog.config_overlay import overlay, key_sources
    cfg = overlay(flown, ["kp.toml"])         # flown config + the one key kp.toml names
    key_sources(cfg)["controller.kp"]         # "kp.toml"
    key_sources(cfg)["controller.kv"]         # "log" (the flown config), or "defaults"

Every command resolves its config this way (docs/INTERFACES.md "Configs as overlays"): the
base is the flown config (the log's /sim/config, or whatif's ``--baseline-config``), else the
defaults (``--config-base defaults``, or a log without a flown config, said in one line); each
``-c`` file is applied on it, then the flags (``--topic``, ``--camera-info``). The
``[requirements]`` table is never taken from a log (quadlog.replay.configs.FLIGHT_SECTIONS).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from quadlog.config import Config, read_toml, to_dict
from quadlog.errors import UsageError

#: the values of ``--config-base``: the flown config (the log's, when it carries one), or
#: the defaults
CONFIG_BASES = ("flown", "defaults")
#: the source of a key nobody set
DEFAULTS = "defaults"
#: the source of a key taken from the flown config the log carries
LOG = "log"

#: an overlay: a TOML file of the keys that change, or ``{section: {key: value}}``
Overlay = str | Path | Mapping[str, Any]


def check_base(value: str) -> str:
    """``value`` if it is a ``--config-base`` choice, else a UsageError (exit 2)."""
    if value not in CONFIG_BASES:
        raise UsageError(f"--config-base {value!r}: choose one of {', '.join(CONFIG_BASES)}")
    return value


def as_overlays(config: Any) -> list[Overlay]:
    """The overlays of a ``config`` argument: None -> none, one file or table -> one, a list
    or tuple -> each (a Config is not an overlay: it is a whole config)."""
    if config is None:
        return []
    if isinstance(config, (str, Path, Mapping)):
        return [config]
    if isinstance(config, (list, tuple)):
        out = []
        for c in config:
            if not isinstance(c, (str, Path, Mapping)):
                raise UsageError(f"a config overlay is a TOML path or a table of sections, got "
                                 f"{type(c).__name__}")
            out.append(c)
        return out
    raise UsageError(f"config must be a Config, a TOML path, a table of sections or a list of "
                     f"those, got {type(config).__name__}")


def overlay(base: Config, overlays: Sequence[Overlay] | Overlay | None,
            label: str = "overrides") -> Config:
    """``base`` with each overlay applied in order: only the keys it names change (an unknown
    key is a ConfigError naming the file, exit 2). A table's keys get the source ``label``."""
    cfg = base
    for ov in as_overlays(overlays):
        if isinstance(ov, Mapping):
            cfg = cfg.with_overrides(ov, source=label)
        else:
            cfg = cfg.with_overrides(read_toml(ov), source=str(ov))
    return cfg


def as_flown(cfg: Config) -> Config:
    """``cfg`` as a flown config known from elsewhere than the log (a scenario's, which its
    simulated log carries on /sim/config): every key's source "log", no key a user's override
    (origins), and the keys a log never sets at their defaults: the [requirements] and
    camera.info_file (quadlog.replay.configs.NEVER_FROM_LOG)."""
    import dataclasses

    from quadlog.config import RequirementsConfig

    never = {"camera.info_file"}
    cam = dataclasses.replace(cfg.camera, info_file="")
    return dataclasses.replace(
        cfg, requirements=RequirementsConfig(), camera=cam, origins=(),
        provenance=tuple((k, LOG) for k, _s in cfg.provenance
                         if not k.startswith("requirements.") and k not in never))


def key_sources(cfg: Config) -> dict[str, str]:
    """Every key (``section.key``, in the order of the config's TOML) -> where its value came
    from: a user's file or flag, "log" (the flown config of the log), or "defaults"."""
    last = dict(cfg.provenance)  # the last source of each key wins
    return {f"{sec}.{k}": last.get(f"{sec}.{k}", DEFAULTS)
            for sec, d in to_dict(cfg).items() for k in d}


def changed_keys(cfg: Config, base: Config | None = None) -> dict[str, list[str]]:
    """source -> the keys it set whose value differs from ``base`` (default: the defaults),
    without the flown config's own keys (source "log")."""
    ref = to_dict(base if base is not None else Config())
    now = to_dict(cfg)
    out: dict[str, list[str]] = {}
    for key, src in key_sources(cfg).items():
        if src in (DEFAULTS, LOG):
            continue
        sec, _, k = key.partition(".")
        if now[sec][k] != ref[sec][k]:
            out.setdefault(src, []).append(key)
    return out


def base_text(base: str) -> str:
    """How a summary's ``config_base`` reads: "flown" -> "the flown config (the log's
    /sim/config)", "defaults" / "defaults (no flown config)" -> as given, a file -> it."""
    if base == "flown":
        return "the flown config (the log's /sim/config)"
    return base


def sources_line(base: str, sources: Mapping[str, str], most: int = 6) -> str:
    """The console's one line: the base and, per file or flag, the keys it set, e.g.
    ``config: the flown config (the log's /sim/config) + kp.toml: controller.kp``."""
    by: dict[str, list[str]] = {}
    for key, src in sources.items():
        if src not in (DEFAULTS, LOG):
            by.setdefault(src, []).append(key)
    parts = []
    for src, keys in by.items():
        more = f" and {len(keys) - most} more" if len(keys) > most else ""
        parts.append(f"{Path(src).name if '/' in src else src}: {', '.join(keys[:most])}{more}")
    return "config: " + base_text(base) + "".join(f" + {p}" for p in parts)


__all__ = ["CONFIG_BASES", "DEFAULTS", "LOG", "as_flown", "as_overlays", "base_text",
           "changed_keys", "check_base", "key_sources", "overlay", "sources_line"]
