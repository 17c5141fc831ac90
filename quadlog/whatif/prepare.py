"""A what-if's inputs from its log: the baseline config resolved as replay resolves it, the
candidates built on it, the analysis window, the reconstruction
(:mod:`quadlog.whatif.reconstruct`) and the recorded positions the fidelity is measured
against; who flew the log."""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadlog.config import Config, read_toml
from quadlog.errors import UsageError
from quadlog.whatif.fidelity import _R_at, recorded_positions

# ---------------------------------------------------------------------------------------------
# candidates


@dataclass(frozen=True)
class Candidate:
    """A named candidate config; ``source`` says where it came from (a file, a sweep value)."""

    name: str
    config: Config
    source: str = ""


def _safe_name(s: str) -> str:
    """A run's name as a file name (traces/NAME.parquet) and a topic segment: letters,
    digits and ``._=+-``, no leading dot."""
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", s).lstrip("._").rstrip("_") or "candidate"


def parse_sweep(text: str) -> tuple[str, str, list[Any]]:
    """``"controller.kp=2,3,4.5"`` -> ("controller", "kp", [2.0, 3.0, 4.5]) (UsageError when
    malformed; the values are validated when applied)."""
    m = re.fullmatch(r"\s*([A-Za-z_]\w*)\.([A-Za-z_]\w*)\s*=\s*(.+)", text or "")
    if not m:
        raise UsageError(f"--sweep must look like section.key=v1,v2,... got {text!r}")
    vals: list[Any] = []
    for raw in m.group(3).split(","):
        v = raw.strip()
        if not v:
            raise UsageError(f"--sweep {text!r} has an empty value")
        low = v.lower()
        if low in ("true", "false"):
            vals.append(low == "true")
            continue
        try:
            vals.append(int(v) if re.fullmatch(r"[+-]?\d+", v) else float(v))
        except ValueError:
            vals.append(v.strip("'\""))
    return m.group(1), m.group(2), vals


def build_candidates(base: Config, candidates: Sequence[Any], sweep: str | None = None
                     ) -> list[Candidate]:
    """Candidates from the ways they can be given (module docstring); unique names."""
    out: list[Candidate] = []
    for i, c in enumerate(candidates):
        if isinstance(c, Candidate):
            out.append(c)
        elif isinstance(c, Config):
            out.append(Candidate(f"candidate{i + 1}", c, "<Config>"))
        elif isinstance(c, tuple) and len(c) == 2 and isinstance(c[1], Config):
            out.append(Candidate(str(c[0]), c[1], "<Config>"))
        elif isinstance(c, tuple) and len(c) == 2 and isinstance(c[1], Mapping):
            # (name, {section: {key: value}}): the keys that change, on the baseline config
            out.append(Candidate(str(c[0]), base.with_overrides(c[1], source=str(c[0])),
                                 f"overrides {dict(c[1])}"))
        elif isinstance(c, (str, Path)):
            p = Path(c)
            data = read_toml(p)  # ConfigError (exit 2) naming the file
            out.append(Candidate(_safe_name(p.stem), base.with_overrides(data, source=str(p)),
                                 str(p)))
        else:
            raise UsageError(f"a candidate must be a Config, a TOML path or (name, Config), "
                             f"got {type(c).__name__}")
    if sweep:
        sec, key, vals = parse_sweep(sweep)
        for v in vals:
            cfg = base.with_overrides({sec: {key: v}}, source=f"--sweep {sweep}")
            out.append(Candidate(_safe_name(f"{sec}.{key}={v}"), cfg, f"--sweep {sec}.{key}={v}"))
    # unique after sanitising: a numeric suffix until the name is free (c1/kp.toml,
    # c2/kp.toml and kp_2.toml are kp, kp_3 and kp_2: none overwrites another's traces)
    safe = [c if _safe_name(c.name) == c.name else Candidate(_safe_name(c.name), c.config,
                                                             c.source) for c in out]
    wanted = {c.name for c in safe}
    used: set[str] = set()
    uniq = []
    for c in safe:
        name, k = c.name, 1
        while name in used or (k > 1 and name in wanted):
            k += 1
            name = f"{c.name}_{k}"
        used.add(name)
        uniq.append(c if name == c.name else Candidate(name, c.config, c.source))
    # the flown config's run, the logged flight, the reconstruction (traces/NAME.parquet)
    for reserved in ("baseline", "logged", "reconstruction"):
        if any(c.name == reserved for c in uniq):
            raise UsageError(f"a candidate may not be called {reserved!r} (rename its file or "
                             "give it another name)")
    return uniq


# ---------------------------------------------------------------------------------------------
# the log


def _baseline(baseline_config: Any) -> Config:
    """A given baseline config, whole: a Config as it is, a TOML file over the defaults (it
    is the config the flight ran, not an overlay), the defaults for None."""
    from quadlog.config import load_config

    if isinstance(baseline_config, Config):
        return baseline_config
    return load_config(baseline_config)


def _pad_from_candidates(cfg: Config, cands: list[Candidate], raw: Sequence[Any],
                         sweep: str | None) -> tuple[Config, list[Candidate], str | None]:
    """The pad (``[replay] target_position``) describes the flight, not the controller: given
    in a candidate's file and not in the flown config, it is the flight's, for the baseline and
    every candidate (which are built again on it). Candidates that give different pads are a
    usage error (exit 2): one flight has one pad."""
    from quadlog.replay.inputs import fixed_target

    if fixed_target(cfg):
        return cfg, cands, None
    pads: dict[tuple[float, ...], list[Candidate]] = {}
    for c in cands:
        if fixed_target(c.config):
            key = tuple(float(x) for x in c.config.replay.target_position)
            pads.setdefault(key, []).append(c)
    if not pads:
        return cfg, cands, None
    if len(pads) > 1:
        raise UsageError("the candidates give different pads ([replay] target_position: "
                         + "; ".join(f"{list(k)} in {', '.join(c.source for c in v)}"
                                     for k, v in pads.items())
                         + "); the pad describes the flight: give one, in every candidate "
                           "or in --baseline-config")
    ((pad, who),) = pads.items()
    src = who[0].config.origin("replay", "target_position") or who[0].source
    base = cfg.with_overrides({"replay": {"target_position": list(pad)}}, source=src)
    return (base, build_candidates(base, raw, sweep),
            f"the pad [replay] target_position = {list(pad)} is taken from {src}: it "
            "describes the flight, so the baseline and every candidate land on it")


def _reconstruct(log: Any, log_path: Path, baseline_config: Any, profile: str,
                 linfo: dict[str, Any], candidates: Sequence[Any], sweep: str | None,
                 adjust: Callable[[Config], Config] | None = None, config_base: str = "flown",
                 window_spec: tuple[Any, Any, bool] = (None, None, False)
                 ) -> tuple[Any, Config, list[Candidate], list[str], Any, Any, Any,
                            dict[str, Any]]:
    """Open the log, resolve the flown config, build the candidates (a bad candidate fails
    before the log is read), read the streams and reconstruct."""
    from quadlog.bagio import open_log
    from quadlog.replay.configs import CONFIG_TOPIC, resolve_config
    from quadlog.replay.inputs import fixed_target, pad_position
    from quadlog.whatif.load import log_roles, pad_target, read_streams
    from quadlog.whatif.reconstruct import reconstruct

    given = _baseline(baseline_config) if baseline_config is not None else None
    cfg0 = given if given is not None else Config()
    if adjust is not None:  # --topic / --camera-info, as replay applies them
        cfg0 = adjust(cfg0)
    own = isinstance(log, (str, Path))
    if own and not log_path.exists():
        raise UsageError("no such file or folder", path=log_path)
    lg = (open_log(str(log_path), profile=profile, topics=cfg0.topics,
                   origins=cfg0.user_set("topics"), vehicle=cfg0.vehicle) if own else log)
    try:
        cfg, notes = resolve_config(lg, log_path, given, config_base=config_base, strict=True)
        if adjust is not None:
            cfg = adjust(cfg)
        notes = [n.replace("the config differs", "the baseline config differs")
                 for n in notes]
        cands = build_candidates(cfg, candidates, sweep)
        cfg, cands, pad_note = _pad_from_candidates(cfg, cands, candidates, sweep)
        if pad_note:
            notes.append(pad_note)
        streams = read_streams(lg, stamps=cfg.replay.stamps)
        # what the reader found (a cut file, recovered chunks, a pose that is an onboard
        # estimate, not motion capture) reaches whatif.json's warnings
        notes.extend(w for w in getattr(lg, "warnings", []) if w not in notes)
        roles = log_roles(lg)
        if ("mocap_target" not in streams and fixed_target(cfg)
                and streams.get("mocap_vehicle") is not None):
            pad = pad_position(lg, cfg)
            streams["mocap_target"] = pad_target(streams["mocap_vehicle"], pad)
            roles = [*roles, "mocap_target"]
            notes.append("no target pose: the target is the fixed pad [replay] target_position "
                         f"= {list(cfg.replay.target_position)} (log world frame), "
                         f"[{', '.join(f'{x:g}' for x in pad)}] m in the paper's, level "
                         "(identity attitude), at rest")
        if CONFIG_TOPIC in (getattr(lg, "topics", None) or {}):
            roles = [*roles, "sim_config"]
        linfo = {**linfo, "controller": flown_controller(lg, baseline_config, config_base)}
        t0_s, t1_s, window = _window(lg, cfg, streams, window_spec, log_path)
        linfo = {**linfo, "window": window}
        rec = reconstruct(streams, cfg, roles=[r for r in roles if r != "sim_config"],
                          path=str(log_path), t0_s=t0_s, t1_s=t1_s)
        linfo = {**linfo, "format": getattr(lg, "format", None),
                 "duration_s": getattr(lg, "duration_s", None)}
    finally:
        if own:
            lg.close()
    stamps = np.asarray(rec.stamp_ns, dtype=np.int64)
    p_log = R_log = None
    mv = streams.get("mocap_vehicle")
    if mv is not None and len(mv.stamp_ns) > 1:  # the raw mocap, on the clock the fit set
        off = float(rec.mocap_clock_offset_s)
        p_log = recorded_positions(np.asarray(mv.stamp_ns), np.asarray(mv.p), stamps, off)
        o = np.argsort(np.asarray(mv.stamp_ns), kind="stable")
        R_log = _R_at(np.asarray(mv.stamp_ns)[o] - int(round(off * 1e9)),
                      np.asarray(mv.R)[o], stamps)
    return rec, cfg, cands, notes, p_log, R_log, roles, linfo


def _window(lg: Any, cfg: Config, streams: Mapping[str, Any],
            spec: tuple[Any, Any, bool], log_path: Path
            ) -> tuple[float | None, float | None, dict[str, Any]]:
    """(t0_s, t1_s for :func:`reconstruct`, whatif.json's ``log.window``): the replay's
    analysis window (quadlog.replay.phases.flight_window, on the log's clock) as the command
    stamps within it, seconds from the first command stamp (None: from the first / to the
    last). No airborne time, or fewer than two commands in the window: exit 2 saying so."""
    from quadlog.replay.phases import command_window, flight_window, t_log_s

    _, win = flight_window(lg, cfg, *spec)
    info = {**win.to_dict(), "flying": win.flying}
    if not win.flying:
        raise UsageError(f"nothing to re-fly: {win.rule}", path=log_path)
    cmd = streams.get("command")
    if cmd is not None and len(cmd.stamp_ns):
        m = win.mask(t_log_s(np.asarray(cmd.log_ns), lg))
        if int(m.sum()) < 2:
            raise UsageError(f"{int(m.sum())} logged commands in the window "
                             f"[{win.start_s:.2f}, {win.end_s:.2f}] s ({win.rule}): nothing "
                             "to re-fly", path=log_path)
    # the replay's mocap clock fit takes its window from the same function
    t0, t1 = command_window(lg, win, cmd)
    return t0, t1, info



def flown_controller(log: Any, baseline_config: Any, config_base: str = "flown"
                     ) -> dict[str, Any]:
    """Who flew the log, as far as it says: ``{"flown_by": text, "baseline_is_flown": bool,
    "why": text}``. Another controller when the log's commands are not the paper's stack's
    (quadlog.replay.summary.other_controller: PX4's or an autopilot's normalised setpoints);
    unknown when the log carries no config of the paper's stack (/sim/config) and none was
    given (``--config-base defaults``: the baseline is assumed); else the paper's stack with
    the config the log or the user gave."""
    from quadlog.replay.configs import CONFIG_TOPIC
    from quadlog.replay.summary import other_controller

    other = other_controller(log)
    if other is not None:
        return {"flown_by": other, "baseline_is_flown": False,
                "why": "the log's commands are another controller's setpoints"}
    if baseline_config is None and (config_base == "defaults" or CONFIG_TOPIC not in (
            getattr(log, "topics", None) or {})):
        return {"flown_by": "unknown", "baseline_is_flown": False,
                "why": f"the log carries no {CONFIG_TOPIC} and no --baseline-config was "
                       "given: the baseline's config is assumed"}
    return {"flown_by": "the paper's stack", "baseline_is_flown": True,
            "why": (f"the log's {CONFIG_TOPIC}" if baseline_config is None
                    else "the given baseline config")}



@dataclass
class LogInputs:
    """A log's what-if inputs, read and reconstructed once by :func:`prepare`, for every
    what-if of that log with the same baseline config, config base, window and profile
    (``whatif(log, candidates, inputs=...)``): the reconstruction, the resolved baseline config
    and what the reader noted, the recorded positions and attitudes at the command stamps (the
    fidelity's reference), the log's roles and whatif.json's ``log`` block.

    ``baselines`` holds the baseline re-flights flown on them, one per (estimator, actuator
    limits, plant rate, divergence rule): a what-if given these inputs re-uses the baseline
    flown for its own choice instead of flying it again, so N what-ifs of one log fly one
    baseline (the same floats: a re-flight is deterministic). ``n_baseline_flights`` counts
    the baselines actually flown."""

    log_path: Path
    rec: Any
    cfg_base: Config
    notes: list[str]
    p_log: np.ndarray | None
    R_log: np.ndarray | None
    roles: Any
    linfo: dict[str, Any]
    #: where the baseline's config came from: "flown", "given" or "defaults"
    base_word: str
    baselines: dict[tuple[Any, ...], Any] = field(default_factory=dict)
    n_baseline_flights: int = 0


def prepare(log: str | Path | Any, baseline_config: Config | str | Path | None = None, *,
            profile: str = "auto", adjust: Callable[[Config], Config] | None = None,
            config_base: str = "flown", from_: str | float | None = None,
            to: str | float | None = None, whole_log: bool = False,
            log_info: dict[str, Any] | None = None) -> LogInputs:
    """Read and reconstruct ``log`` once for several what-ifs (the arguments are
    :func:`quadlog.whatif.whatif`'s of the same names). Raises what that what-if would raise
    reading the log: UsageError, ConfigError, MissingTopicError (exit 2)."""
    from quadlog.config_overlay import check_base
    from quadlog.replay.summary import log_stem

    log_path = Path(log) if isinstance(log, (str, Path)) else Path(str(getattr(log, "path", "")))
    linfo = dict(log_info or {"path": str(log_path), "name": log_stem(log_path)})
    check_base(config_base)
    rec, cfg, _cands, notes, p_log, R_log, roles, linfo = _reconstruct(
        log, log_path, baseline_config, profile, linfo, (), None, adjust, config_base,
        (from_, to, whole_log))
    return LogInputs(log_path, rec, cfg, notes, p_log, R_log, roles, linfo,
                     "given" if baseline_config is not None else config_base)
