"""Which config a replay runs: the user's (a Config or a TOML path), else the one the flight's
controller ran as the log carries it (/sim/config, written by ``quadlog simulate``), else the
defaults. One resolution shared by every flow that replays a log."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from quadlog.config import SPEED_ONLY_KEYS, Config, load_config, to_dict
from quadlog.errors import UsageError


def _resolve_config(config: Any) -> Config:
    """``config`` without a log: a whole Config as it is, else the defaults with the overlays
    (quadlog.config_overlay.overlay: a path, a table, or a list of them)."""
    if isinstance(config, Config):
        return config
    from quadlog.config_overlay import overlay

    return overlay(load_config(None), config)


#: topic on which ``quadlog simulate`` records the effective config (std_msgs/String, TOML)
CONFIG_TOPIC = "/sim/config"
#: topic on which ``quadlog simulate`` records which onboard estimator flew (std_msgs/String:
#: "vision" or "noisy_truth")
ESTIMATOR_TOPIC = "/sim/estimator"


def flown_estimator(log: Any) -> tuple[str | None, str]:
    """Which estimator the flight's controller was fed, and where that comes from.

    ESTIMATOR_TOPIC when the log has it; else the header comment ``# quadlog simulate: ...,
    estimator X`` that every ``quadlog simulate`` wrote on /sim/config; else ``(None, why)``:
    unknown (a real flight, or an old simulated log without the record)."""
    import re

    topics = getattr(log, "topics", None) or {}
    if not hasattr(log, "iter_messages"):
        return None, "the log cannot be searched for the record"
    try:
        if ESTIMATOR_TOPIC in topics:
            for _t, m in log.iter_messages(ESTIMATOR_TOPIC):
                return str(m.data).strip(), ESTIMATOR_TOPIC
        if CONFIG_TOPIC in topics:
            for _t, m in log.iter_messages(CONFIG_TOPIC):
                first = str(m.data).split("\n", 1)[0]
                hit = re.match(r"#\s*quadlog simulate:.*\bestimator\s+([A-Za-z_]+)", first)
                if hit:
                    return hit.group(1), f"{CONFIG_TOPIC}'s header comment"
                break
    except Exception as err:  # noqa: BLE001 - an unreadable record is "unknown"
        return None, f"the record could not be read ({type(err).__name__}: {err})"
    if CONFIG_TOPIC in topics:
        return None, (f"the log carries {CONFIG_TOPIC} but no record of the estimator that "
                      f"flew ({ESTIMATOR_TOPIC})")
    return None, f"the log has no record of the onboard estimator ({ESTIMATOR_TOPIC})"


#: what a log's /sim/config may set (the flown config, the base of every command unless
#: ``--config-base defaults``): the keys that describe the flight (the vehicle, the controller
#: it flew, the camera's intrinsics and mounting, the estimator, the tags and the onboard
#: detector's settings: tag sizes, target id, quad_decimate ..., without which a vision replay
#: does not reproduce the flight). Tolerances ([replay]), the [requirements] the verdicts judge
#: against, worker and thread counts, topics and output options never come from a log: a log
#: that set ``thrust_tol_N = 1e6`` made commands_match pass on commands scaled by 1.3, one
#: that set ``vision.workers = 32`` started 27 processes for a 1 s log.
FLIGHT_SECTIONS = ("vehicle", "controller", "camera", "kalman")
FLIGHT_KEYS = {"vision": ("backend", "family", "quad_decimate", "refine_edges", "tag_size",
                          "tag_sizes", "target_id", "ambiguity_ratio", "corner_refine")}
#: keys of FLIGHT_SECTIONS a log never sets: anything that makes quadlog open a file (a log
#: naming ``info_file = "/dev/zero"`` made the replay read 6 GB and fail with a MemoryError)
NEVER_FROM_LOG = frozenset({("camera", "info_file")})


def _flight_part(data: dict[str, Any]) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """(the keys of ``data`` that describe the flight, the dotted keys left out)."""
    keep: dict[str, dict[str, Any]] = {}
    left: list[str] = []
    for sec, val in data.items():
        if not isinstance(val, dict):
            left.append(str(sec))
            continue
        for k, v in val.items():
            if (sec in FLIGHT_SECTIONS or k in FLIGHT_KEYS.get(sec, ())) \
                    and (sec, k) not in NEVER_FROM_LOG:
                keep.setdefault(sec, {})[k] = v
            else:
                left.append(f"{sec}.{k}")
    return keep, left


def _embedded_data(log: Any, log_path: str, notes: list[str]) -> dict[str, Any] | None:
    """The log's /sim/config as parsed TOML, validated (a bad one becomes a note)."""
    import tomllib

    from quadlog.config import MAX_CONFIG_BYTES, config_from_dict

    topics = getattr(log, "topics", None) or {}
    if CONFIG_TOPIC not in topics or not hasattr(log, "iter_messages"):
        return None
    try:
        for _t, m in log.iter_messages(CONFIG_TOPIC):
            text = str(m.data)
            if len(text) > MAX_CONFIG_BYTES:
                raise ValueError(f"{len(text)} bytes, more than the {MAX_CONFIG_BYTES} a "
                                 "config may have")
            data = tomllib.loads(text)
            config_from_dict(data, source=f"{log_path}:{CONFIG_TOPIC}")
            return data
    except RecursionError:
        notes.append(f"{CONFIG_TOPIC} could not be used: nested too deeply")
    except Exception as err:  # noqa: BLE001 - an unreadable embedded config is only a note
        notes.append(f"{CONFIG_TOPIC} could not be used: {str(err)[:300]}")
    return None


def _embedded_config(log: Any, log_path: str, notes: list[str]) -> Config | None:
    """The config carried by the log on /sim/config, if any (a bad one becomes a note)."""
    from quadlog.config import config_from_dict

    data = _embedded_data(log, log_path, notes)
    if data is None:
        return None
    # every key is written there: none of them is a user's override (the log's CameraInfo
    # still wins over its [camera], no fixed pad is "set")
    return config_from_dict(data, source=f"{log_path}:{CONFIG_TOPIC}").replace(origins=())


def _config_diff(a: Config, b: Config, most: int = 4) -> str:
    da, db = to_dict(a), to_dict(b)
    keys = [f"{sec}.{k}" for sec in da for k in da[sec] if da[sec][k] != db.get(sec, {}).get(k)
            and (sec, k) not in SPEED_ONLY_KEYS]
    more = f" and {len(keys) - most} more" if len(keys) > most else ""
    return ", ".join(keys[:most]) + more if keys else "no key (hash only)"


def flown_config(log: Any, log_path: str | Path, notes: list[str] | None = None,
                 base: Config | None = None) -> tuple[Config | None, list[str]]:
    """The flown config the log carries: ``base`` (default: the defaults) with the keys of the
    log's CONFIG_TOPIC that describe the flight (FLIGHT_SECTIONS, FLIGHT_KEYS, never
    NEVER_FROM_LOG), their source "log" (not a user's override: the log's CameraInfo still wins
    over its [camera]); and the dotted keys of CONFIG_TOPIC left out. None when the log has no
    usable CONFIG_TOPIC (a bad one is a note)."""
    from quadlog.config_overlay import LOG

    data = _embedded_data(log, str(log_path), notes if notes is not None else [])
    if data is None:
        return None, []
    keep, left = _flight_part(data)
    cfg = base if base is not None else Config()
    return cfg.with_overrides(keep, source=f"{log_path}:{CONFIG_TOPIC}", label=LOG,
                              user=False), sorted(left)


def resolve_config(log: Any, log_path: str | Path, config: Any, *,
                   config_base: str = "flown", resolved: Config | None = None,
                   sources: dict[str, Any] | None = None, strict: bool = False
                   ) -> tuple[Config, list[str]]:
    """The config to replay ``log`` with, and the notes that say where it came from.

    ``config``: None, a TOML path, a table of sections or a list of those: overlays, each
    changing only the keys it names, on the base; or a whole :class:`Config` (a library
    user's, or batch's resolved one), used as it is (``resolved`` is ignored: kept for the
    callers that loaded it first). The base (``config_base``): "flown", the
    flown config the log carries (:func:`flown_config`), else the defaults with a note (or a
    UsageError with ``strict``: whatif); "defaults": the defaults. ``resolved``: ``config``
    already loaded (a Config given whole; not loaded again). ``sources`` (filled in when
    given): ``{"base": "flown" | "defaults" | "defaults (no flown config)" | "<Config>",
    "log_ignored": [keys of the log's config not taken]}``; the per-key map is
    :func:`quadlog.config_overlay.key_sources` of the result."""
    from quadlog.config_overlay import LOG, check_base, overlay

    check_base(config_base)
    notes: list[str] = []
    src: dict[str, Any] = {"log_ignored": []}
    whole = config if isinstance(config, Config) else None
    flown, left = (flown_config(log, log_path, notes) if config_base == "flown"
                   else (None, []))
    no_flown = (f"the log carries no flown config ({CONFIG_TOPIC}): the base is the defaults "
                "(the paper's Table I)")
    if whole is not None:  # a whole config (a library user's; batch's, resolved per log)
        cfg = whole
        has_log = any(s == LOG for _k, s in cfg.provenance)
        if has_log:
            src["base"] = "flown"
        elif config_base == "defaults":
            src["base"] = "defaults"
        elif flown is not None:
            src["base"] = "<Config>"
            diff = _flight_diff(flown, cfg)
            if diff:
                notes.append(f"the config differs from the one the flight ran ({CONFIG_TOPIC})"
                             f" in {diff}: commands are not expected to match")
        else:
            src["base"] = "defaults (no flown config)"
            notes.append(no_flown)
    else:
        if flown is not None:
            base, src["base"] = flown, "flown"
            src["log_ignored"] = left
        elif config_base == "defaults":
            base, src["base"] = Config(), "defaults"
        else:
            if strict:
                raise UsageError(
                    f"the log has no flown config ({CONFIG_TOPIC}): give the config the flight "
                    "ran (--baseline-config FILE), or --config-base defaults to assume the "
                    "defaults", path=log_path)
            base, src["base"] = Config(), "defaults (no flown config)"
            notes.append(no_flown)
        cfg = overlay(base, config)
        if flown is not None:
            diff = _flight_diff(flown, cfg)
            if diff:
                notes.append(f"your config changes the flown config in {diff}: commands are "
                             "not expected to match")
    if sources is not None:
        sources.update(src)
    return cfg, notes


def _flight_diff(flown: Config, cfg: Config, most: int = 4) -> str:
    """The keys describing the flight (FLIGHT_SECTIONS, FLIGHT_KEYS) where ``cfg`` differs
    from ``flown``, as text ("" when none)."""
    da, db = to_dict(flown), to_dict(cfg)
    keys = [f"{sec}.{k}" for sec in da for k in da[sec]
            if (sec in FLIGHT_SECTIONS or k in FLIGHT_KEYS.get(sec, ()))
            and (sec, k) not in NEVER_FROM_LOG and da[sec][k] != db[sec][k]]
    more = f" and {len(keys) - most} more" if len(keys) > most else ""
    return ", ".join(keys[:most]) + more if keys else ""
