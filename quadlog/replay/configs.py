"""Which config a replay runs: the user's (a Config or a TOML path), else the one the flight's
controller ran as the log carries it (/sim/config, written by ``quadlog simulate``), else the
defaults. One resolution shared by every flow that replays a log."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from quadlog.config import SPEED_ONLY_KEYS, Config, config_hash, load_config, to_dict


def _resolve_config(config: Config | str | Path | None) -> Config:
    if isinstance(config, Config):
        return config
    return load_config(config)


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


#: what a log's /sim/config may set without ``--config``: the keys that describe the flight
#: (the vehicle, the controller it flew, the camera's intrinsics and mounting, the estimator,
#: the tags and the onboard detector's settings: tag sizes, target id, quad_decimate ...,
#: without which a vision replay does not reproduce the flight). Tolerances ([replay]), worker
#: and thread counts, topics and output options never come from a log: a log that set
#: ``thrust_tol_N = 1e6`` made commands_match pass on commands scaled by 1.3, one that set
#: ``vision.workers = 32`` started 27 processes for a 1 s log.
FLIGHT_SECTIONS = ("vehicle", "controller", "camera", "kalman")
FLIGHT_KEYS = {"vision": ("backend", "family", "quad_decimate", "refine_edges", "tag_size",
                          "tag_sizes", "target_id", "ambiguity_ratio", "corner_refine")}


def _flight_part(data: dict[str, Any]) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """(the keys of ``data`` that describe the flight, the dotted keys left out)."""
    keep: dict[str, dict[str, Any]] = {}
    left: list[str] = []
    for sec, val in data.items():
        if not isinstance(val, dict):
            left.append(str(sec))
            continue
        for k, v in val.items():
            if sec in FLIGHT_SECTIONS or k in FLIGHT_KEYS.get(sec, ()):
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


def resolve_config(log: Any, log_path: str | Path, config: Config | str | Path | None, *,
                   resolved: Config | None = None, sources: dict[str, Any] | None = None
                   ) -> tuple[Config, list[str]]:
    """The config to replay ``log`` with, and the notes that say where it came from.

    ``config`` None: the defaults, with the keys of the log's embedded config (CONFIG_TOPIC)
    that describe the flight (FLIGHT_SECTIONS, FLIGHT_KEYS); its other keys (tolerances,
    worker counts, output options) are left out with a note. A config given by the user wins
    whole; when it differs from the embedded one the notes say in which keys (commands are
    then not expected to match). ``resolved``: ``config`` already loaded (it is not loaded
    again). ``sources`` (filled in when given): where the keys came from, for the summary:
    {"user": path or "<Config>" or None, "log": [dotted keys], "log_ignored": [...],
    "defaults": "every other key"}."""
    cfg = resolved if resolved is not None else _resolve_config(config)
    notes: list[str] = []
    src: dict[str, Any] = {"user": None if config is None else
                           (str(config) if not isinstance(config, Config) else "<Config>"),
                           "log": [], "log_ignored": [], "defaults": "every other key"}
    data = _embedded_data(log, str(log_path), notes)
    if data is not None:
        from quadlog.config import config_from_dict

        embedded = config_from_dict(data, source=f"{log_path}:{CONFIG_TOPIC}").replace(origins=())
        if config is None:
            keep, left = _flight_part(data)
            if keep:  # the log's keys are not a user's override (origins kept as they were)
                cfg = cfg.with_overrides(keep, source=f"{log_path}:{CONFIG_TOPIC}").replace(
                    origins=cfg.origins)
            src["log"] = sorted(f"{s}.{k}" for s, d in keep.items() for k in d)
            src["log_ignored"] = sorted(left)
            notes.append(f"using the config the flight's controller ran ({CONFIG_TOPIC} in "
                         "the log) for the keys that describe the flight ([vehicle], "
                         "[controller], [camera], [kalman], the tags and the detector in "
                         "[vision]); pass --config to replay another one")
            if left:
                more = f" and {len(left) - 6} more" if len(left) > 6 else ""
                notes.append(f"keys of {CONFIG_TOPIC} not taken from the log (tolerances, "
                             "worker counts and output options come from your flags or the "
                             f"defaults): {', '.join(sorted(left)[:6])}{more}")
        elif embedded is not None and config_hash(embedded) != config_hash(cfg):
            notes.append(f"the replay config differs from the one the flight ran "
                         f"({CONFIG_TOPIC}) in {_config_diff(embedded, cfg)}: commands "
                         "are not expected to match")
    if sources is not None:
        sources.update(src)
    return cfg, notes
