"""Which config a replay runs: the user's (a Config or a TOML path), else the one the flight's
controller ran as the log carries it (/sim/config, written by ``quadlog simulate``), else the
defaults. One resolution shared by every flow that replays a log."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from quadlog.config import Config, config_hash, load_config, to_dict


def _resolve_config(config: Config | str | Path | None) -> Config:
    if isinstance(config, Config):
        return config
    return load_config(config)


#: topic on which ``quadlog simulate`` records the effective config (std_msgs/String, TOML)
CONFIG_TOPIC = "/sim/config"


def _embedded_config(log: Any, log_path: str, notes: list[str]) -> Config | None:
    """The config carried by the log on /sim/config, if any (a bad one becomes a note)."""
    import tomllib

    from quadlog.config import config_from_dict

    topics = getattr(log, "topics", None) or {}
    if CONFIG_TOPIC not in topics or not hasattr(log, "iter_messages"):
        return None
    try:
        for _t, m in log.iter_messages(CONFIG_TOPIC):
            cfg = config_from_dict(tomllib.loads(str(m.data)), source=f"{log_path}:{CONFIG_TOPIC}")
            # every key is written there: none of them is a user's override (the log's
            # CameraInfo still wins over its [camera], no fixed pad is "set")
            return cfg.replace(origins=())
    except Exception as err:  # noqa: BLE001 - an unreadable embedded config is only a note
        notes.append(f"{CONFIG_TOPIC} could not be used: {err}")
    return None


def _config_diff(a: Config, b: Config, most: int = 4) -> str:
    da, db = to_dict(a), to_dict(b)
    keys = [f"{sec}.{k}" for sec in da for k in da[sec] if da[sec][k] != db.get(sec, {}).get(k)]
    more = f" and {len(keys) - most} more" if len(keys) > most else ""
    return ", ".join(keys[:most]) + more if keys else "no key (hash only)"


def resolve_config(log: Any, log_path: str | Path, config: Config | str | Path | None, *,
                   resolved: Config | None = None) -> tuple[Config, list[str]]:
    """The config to replay ``log`` with, and the notes that say where it came from.

    ``config`` None: the log's embedded config (CONFIG_TOPIC) when it has one, else the
    defaults. A config given by the user wins; when it differs from the embedded one the notes
    say in which keys (commands are then not expected to match). ``resolved``: ``config``
    already loaded (it is not loaded again)."""
    cfg = resolved if resolved is not None else _resolve_config(config)
    notes: list[str] = []
    embedded = _embedded_config(log, str(log_path), notes)
    if embedded is not None:
        if config is None:
            cfg = embedded
            notes.append(f"using the config the flight's controller ran ({CONFIG_TOPIC} in "
                         "the log); pass --config to replay another one")
        elif config_hash(embedded) != config_hash(cfg):
            notes.append(f"the replay config differs from the one the flight ran "
                         f"({CONFIG_TOPIC}) in {_config_diff(embedded, cfg)}: commands "
                         "are not expected to match")
    return cfg, notes
