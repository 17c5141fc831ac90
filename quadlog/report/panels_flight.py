"""The report's panels of the flight itself: safety (altitude, clearance, the CBF), tracking
(positions, velocities, attitude and rate setpoints, the top view), control (thrust and
torque) and the actuators (motor thrusts). Registered with :func:`quadlog.report.panels.panel`
in reading order within each section."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from html import escape
from typing import Any

import numpy as np

from quadlog.report.fmt import get
from quadlog.report.model import (
    C_BLUE,
    C_DANGER,
    C_GREEN,
    C_GREY,
    C_ORANGE,
    C_PURPLE,
    C_RED,
    C_TRUTH,
    RUN_COLOURS,
    XYZ,
    Chart,
    Ctx,
    Getter,
    Panel,
    Run,
    Series,
    Shade,
    _cache,
    _norm_diff,
    _pick,
    axes_vs_truth,
    c,
    col,
    diff,
    euler_deg,
    has,
    motor_thrusts,
    neg,
    xyz_series,
)
from quadlog.report.panels import panel

# ---------------------------------------------------------------------------------------------
# the panels, in reading order


def _stamps(r: Run) -> np.ndarray | None:
    if "stamp_ns" not in r.df.columns or not len(r.df):
        return None
    return np.asarray(r.df["stamp_ns"].to_numpy(), dtype=np.float64)


@panel
def panel_fidelity(ctx: Ctx) -> Panel:
    """Fidelity: the baseline re-flight against the recorded flight."""
    fid = ctx.extras.get("fidelity")
    pid, title = "plot-fidelity", "Fidelity: the baseline re-flight against the recorded flight"
    if not isinstance(fid, Mapping) or len(ctx.runs) < 2:
        return Panel(pid, title, "", omit=True, section="summary")  # a comparison's only
    names = [r.name for r in ctx.runs]
    lg, bl = fid.get("logged"), fid.get("baseline")
    if lg not in names or bl not in names:
        return Panel(pid, title, "", missing=f"no runs named {lg!r} and {bl!r}",
                     section="summary")
    rec = ctx.runs[names.index(lg)]
    base = ctx.runs[names.index(bl)]
    thr = fid.get("threshold_m")
    thr = float(thr) if isinstance(thr, (int, float)) else float("nan")

    def base_on_rec(name: str) -> Getter:
        def g(r: Run) -> np.ndarray | None:
            if r is not rec:
                return None
            xs, xb, yb = _stamps(rec), _stamps(base), col(base.df, name)
            if xs is None or xb is None or yb is None:
                return None
            ok = np.isfinite(yb)
            if ok.sum() < 2:
                return None
            y = np.interp(xs, xb[ok], yb[ok], left=np.nan, right=np.nan)
            return y
        return g

    def distance(r: Run) -> np.ndarray | None:
        parts = []
        for a in "xyz":
            b = base_on_rec(f"p_vehicle_{a}")(r)
            v = col(r.df, f"p_vehicle_{a}") if r is rec else None
            if b is None or v is None:
                return None
            parts.append(b - v)
        return np.sqrt(np.sum(np.square(parts), axis=0))

    def base_height(r: Run) -> np.ndarray | None:
        y = base_on_rec("s_true_z")(r)
        return None if y is None else -y

    def rec_only(name: str) -> Getter:
        return lambda r: neg(name)(r) if r is rec else None

    return Panel(pid, title,
                 f"How far the counterfactual can be trusted: the baseline re-flight ({bl}, the "
                 f"flown configuration re-flown on the reconstructed disturbances) against the "
                 f"recorded flight ({lg}). Top: distance between the two vehicle positions "
                 f"(world frame), red the departure threshold {thr:g} m; below: the height "
                 "above the target -s_z of both (truth). Differences between the candidates "
                 "smaller than this distance are inside the counterfactual's error.",
                 [Chart("||p_baseline - p_recorded|| [m]",
                        [Series("distance baseline - recorded", distance, C_RED)],
                        refs=[(thr, "departure threshold", C_DANGER)], height=170),
                  Chart("height above target [m]",
                        [Series("-s_z recorded (truth)", rec_only("s_true_z"), C_TRUTH),
                         Series("-s_z baseline re-flight (truth)", base_height, C_BLUE,
                                dash=True)], height=170)],
                 section="summary", wide=True, chart_cols=2)


@panel
def panel_altitude(ctx: Ctx) -> Panel:
    """Relative altitude above the target."""
    g = ctx.gamma_m
    sdz = float(-ctx.s_d_m[2])

    def inside(r: Run) -> np.ndarray | None:
        sz = col(r.df, "s_true_z")
        sz = sz if sz is not None else col(r.df, "s_z")
        return None if sz is None else np.abs(sz) < g

    return Panel("plot-altitude", "Relative altitude above the target",
                 f"Height above the target -s_z (ERRATA: positive up): estimate, and truth "
                 f"(dark, dashed, drawn on top). Dotted: desired -s_d_z = {sdz:g} m; red: the "
                 f"collision radius gamma = {g:g} m (eq. 40); shaded where |s_z| < gamma "
                 f"(h(s) < 0, a safety violation; on truth when the log has it).",
                 [Chart("height above target [m]",
                        [Series("-s_z (estimate)", neg("s_z"), C_BLUE),
                         Series("-s_z (truth)", neg("s_true_z"), C_TRUTH, dash=True, width=1.2,
                                truth=True)],
                        refs=[(sdz, "-s_d_z", C_ORANGE), (g, "gamma", C_DANGER)],
                        shades=[Shade("|s_z| < gamma", inside, C_DANGER)], height=260)],
                 section="safety")


@panel
def panel_clearance(ctx: Ctx) -> Panel:
    """Clearance |s_z| - gamma."""
    return Panel("plot-clearance", "Clearance |s_z| - gamma",
                 "The safety margin of (40): >= 0 is safe. Estimate and truth (dark, dashed).",
                 [Chart("clearance [m]",
                        [Series("clearance (estimate)", c("clearance_m"), C_BLUE),
                         Series("clearance (truth)", c("clearance_true_m"), C_TRUTH, dash=True,
                                width=1.5, truth=True)],
                        refs=[(0.0, "0", C_DANGER)])], section="safety")


@panel
def panel_u_z(ctx: Ctx) -> Panel:
    """Translational control on z."""
    return Panel("plot-u-z", "Translational control on z: nominal U_z and safe U_c_z",
                 f"World frame, z down: U_z < 0 pushes up; hover is U_z = -g = "
                 f"{-ctx.g_mps2:g} m/s^2. U is the nominal law (23), U_c the CBF-QP output (43); "
                 "shaded where the CBF constraint is active.",
                 [Chart("U_z [m/s^2] (z down)",
                        [Series("U_z (nominal, 23)", c("U_z"), C_BLUE),
                         Series("U_c_z (after CBF-QP, 43)", c("U_c_z"), C_RED, dash=True)],
                        refs=[(-ctx.g_mps2, "hover -g", C_GREY)],
                        shades=[Shade("CBF active", c("cbf_active"), C_PURPLE)])], section="safety")


@panel
def panel_relative_position(ctx: Ctx) -> Panel:
    """Relative position s, estimate and truth."""
    return Panel("plot-relative-position", "Relative position s = p - p_t: estimate vs truth",
                 "World frame (z down). Solid: the state estimate the controller used; dark "
                 "dashed, on top: mocap / simulator truth.",
                 [Chart(f"s_{a} [m]", [Series(f"s_{a}", c(f"s_{a}"), XYZ[i]),
                                       Series(f"s_true_{a} (truth)", c(f"s_true_{a}"), C_TRUTH,
                                              dash=True, width=1.5, truth=True)], height=170)
                  for i, a in enumerate("xyz")], section="tracking")


def _s_ref(r: Any) -> list[float] | None:
    """The run's reachable tracking reference (summary tracking.position_s_ref_m), if any."""
    trk = r.summary.get("tracking") if isinstance(r.summary, Mapping) else None
    ref = trk.get("position_s_ref_m") if isinstance(trk, Mapping) else None
    return list(ref) if isinstance(ref, (list, tuple)) and len(ref) == 3 else None


def _error_axis(i: int, a: str) -> Any:
    """s_a - s_ref_a against the run's reachable reference, else e_p_a (= s - s_d)."""
    def g(r: Any) -> Any:
        ref = _s_ref(r)
        s = col(r.df, f"s_{a}")
        if ref is not None and s is not None:
            return s - float(ref[i])
        return col(r.df, f"e_p_{a}")
    return g


def _rate(name: str) -> Getter:
    """d/dt of column ``name`` on the run's time (central differences; NaN across repeated
    stamps)."""
    def g(r: Run) -> np.ndarray | None:
        y = col(r.df, name)
        if y is None or len(y) < 3:
            return None
        t = r.t
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.gradient(y, t) if np.all(np.diff(t) > 0) else None
        return d
    return g


def _sum(*gs: Getter) -> Getter:
    def g(r: Run) -> np.ndarray | None:
        parts = [f(r) for f in gs]
        if any(p is None for p in parts):
            return None
        return np.sum(np.stack(parts), axis=0)  # type: ignore[arg-type]
    return g


def _const(v: float) -> Getter:
    return lambda r: np.full(len(r.df), float(v)) if len(r.df) else None


WORLD_MISSING = ("no world-frame positions: the log has no mocap or simulator truth of the "
                 "vehicle and the target (the estimate is relative to the target: see "
                 "Relative position)")


@panel
def panel_world_position(ctx: Ctx) -> Panel:
    """World-frame position: setpoint, estimate, truth."""
    charts = []
    for i, a in enumerate("xyz"):
        pt = c(f"p_target_{a}")
        charts.append(Chart(
            f"p_{a} [m]" + (" (z down)" if a == "z" else ""),
            [Series(f"p_{a} setpoint (p_t + s_d)", _sum(pt, _const(ctx.s_d_m[i])), C_ORANGE,
                    dash=True),
             Series(f"p_{a} estimate (p_t + s)", _sum(pt, c(f"s_{a}")), XYZ[i]),
             Series(f"p_{a} truth", c(f"p_vehicle_{a}"), C_TRUTH, dash=True, width=1.2,
                    truth=True)], height=170))
    miss = None if any(has(r, "p_target_x", "p_vehicle_x") for r in ctx.runs) else WORLD_MISSING
    return Panel("plot-world-position", "World-frame position: setpoint, estimate and truth",
                 "The vehicle in the world frame (paper convention, z down): the setpoint "
                 "p_t + s_d (the target's mocap / truth position plus the desired offset s_d), "
                 "the estimate p_t + s (the state estimate the controller used, put on the "
                 "target's position) and the truth p (mocap / simulator), dark dashed on top. "
                 "The setpoint is the configuration's raw s_d: when it lies inside the "
                 "collision radius the CBF holds the vehicle at the feasible s_d' instead (see "
                 "Position errors).",
                 charts, missing=miss, section="tracking")


@panel
def panel_world_velocity(ctx: Ctx) -> Panel:
    """World-frame velocity: setpoint, estimate, truth."""
    charts = []
    for i, a in enumerate("xyz"):
        vt = _rate(f"p_target_{a}")
        charts.append(Chart(
            f"v_{a} [m/s]" + (" (z down)" if a == "z" else ""),
            [Series(f"v_{a} setpoint (v_t)", vt, C_ORANGE, dash=True),
             Series(f"v_{a} estimate (v_t + e_v)", _sum(vt, c(f"e_v_{a}")), XYZ[i]),
             Series(f"v_{a} truth", _rate(f"p_vehicle_{a}"), C_TRUTH, dash=True, width=1.2,
                    truth=True)], height=170))
    miss = None if any(has(r, "p_target_x", "p_vehicle_x") for r in ctx.runs) else WORLD_MISSING
    return Panel("plot-world-velocity", "World-frame velocity: setpoint, estimate and truth",
                 "World frame (z down): the setpoint velocity is the target's v_t (s_d is "
                 "constant), the estimate v_t + e_v (the relative velocity the controller used "
                 "on the target's velocity), the truth the vehicle's; v_t and the truth are "
                 "central differences of the mocap / truth positions.",
                 charts, missing=miss, section="tracking")


@panel
def panel_position_errors(ctx: Ctx) -> Panel:
    """Position errors against the reference the tracking figures use (the CBF-feasible s_d',
    the APF's settled mean, else s_d)."""
    ref = _s_ref(ctx.runs[0]) if ctx.runs else None
    kind = (get(ctx.summary, "tracking.position_reference") or "s_d") if ref else "s_d"
    name = {"cbf_feasible": "s_d'", "settled_mean": "s_ref"}.get(str(kind), "s_d")
    cap = (f"s - {name} (world, z down) on the replayed estimate, {name} = "
           f"[{', '.join(f'{x:.3g}' for x in ref)}] m: the reference the tracking figures "
           "and settling use (the raw s_d is unreachable under the CBF)" if ref is not None
           else "e_p = s - s_d (world, z down) on the replayed estimate.")
    label = "e_p" if ref is None else f"s-{name}"
    return Panel("plot-position-errors", f"Position errors {label}", cap,
                 [Chart(f"{label} [m]", [Series(f"{label}_{a}", _error_axis(i, a), XYZ[i])
                                         for i, a in enumerate("xyz")],
                        refs=[(0.0, "", "#999999")])],
                 section="tracking")


@panel
def panel_velocity(ctx: Ctx) -> Panel:
    """Relative velocity e_v, estimate and truth."""
    return Panel("plot-velocity", "Relative velocity e_v: estimate vs truth",
                 "World frame (z down); truth dark dashed on top.",
                 axes_vs_truth("e_v_{a} [m/s]", "e_v", "e_v_true"), section="tracking")


@panel
def panel_attitude_errors(ctx: Ctx) -> Panel:
    """Attitude errors e_R."""
    return Panel("plot-attitude-errors", "Attitude errors e_R",
                 "e_R (eq. 29, body FRD) between the IMU attitude and R_d of (25). Line: mean "
                 "per drawing bin; light band: min..max in the bin, so chatter shows as a band "
                 "instead of filling the panel (zoom in for the samples).",
                 [Chart("e_R [rad]", xyz_series("e_R", envelope=True),
                        refs=[(0.0, "", "#999999")])],
                 section="tracking")


@panel
def panel_attitude_setpoints(ctx: Ctx) -> Panel:
    """Attitude setpoint vs actual, per axis."""
    names = ("roll", "pitch", "yaw")
    return Panel("plot-attitude-setpoints", "Attitude: setpoint R_d vs actual R, per axis",
                 "ZYX Euler angles of the desired attitude R_d (25) and the IMU attitude R "
                 "(body FRD to world z down), degrees; yaw unwrapped.",
                 [Chart(f"{names[k]} [deg]",
                        [Series(f"{names[k]} setpoint", euler_deg("R_d", k), C_ORANGE, dash=True),
                         Series(f"{names[k]} actual", euler_deg("R", k), C_BLUE)], height=170)
                  for k in range(3)], section="tracking")


@panel
def panel_rate_setpoints(ctx: Ctx) -> Panel:
    """Body rate setpoint vs actual, per axis."""
    return Panel("plot-rate-setpoints", "Body rates: setpoint Omega_d vs actual Omega, per axis",
                 "Desired body rate Omega_d (from (25) and the differentiator) against the IMU "
                 "rate Omega (body FRD).",
                 [Chart(f"Omega_{a} [rad/s]",
                        [Series(f"Omega_d_{a} setpoint", c(f"Omega_d_{a}"), C_ORANGE, dash=True),
                         Series(f"Omega_{a} actual", c(f"Omega_{a}"), C_BLUE, envelope=True)],
                        height=170) for a in "xyz"], section="tracking")


@panel
def panel_thrust(ctx: Ctx) -> Panel:
    """Thrust: logged vs recomputed."""
    multi = len(ctx.runs) > 1
    cap = ("Collective thrust f (eq. 24) of every run in its colour: the logged flight's onboard "
           "command (f logged) and each run's own command (f: the replay's recomputation, or "
           "what a re-flight's controller commanded); below, a run's f minus its logged f, "
           "where it has one." if multi else
           "Collective thrust f (eq. 24): the logged onboard command (grey, wide) and this "
           "replay's recomputation; below, recomputed - logged.")
    return Panel("plot-thrust", "Thrust: commanded per run" if multi else
                 "Thrust: logged vs recomputed", cap,
                 [Chart("f [N]", [Series("f logged", c("f_log"), C_GREY, width=2.5),
                                  Series("f" if multi else "f recomputed", c("f"), C_BLUE,
                                         dash=True)]),
                  Chart("diff [N]", [Series("f - f_log", diff("f", "f_log"), C_RED)],
                        refs=[(0.0, "", "#999999")], height=150)], section="control")


@panel
def panel_torque(ctx: Ctx) -> Panel:
    """Torque: logged vs recomputed, per axis."""
    multi = len(ctx.runs) > 1
    charts = []
    for i, a in enumerate("xyz"):
        charts.append(Chart(f"tau_{a} [N m]",
                            [Series(f"tau_{a} logged", c(f"tau_log_{a}"), C_GREY, width=2.5,
                                    envelope=True),
                             Series(f"tau_{a}" if multi else f"tau_{a} recomputed",
                                    c(f"tau_{a}"), XYZ[i], dash=True, envelope=True)],
                            height=160))
    charts.append(Chart("tau - tau_log [N m]",
                        [Series(f"tau_{a} - logged", diff(f"tau_{a}", f"tau_log_{a}"), XYZ[i],
                                width=1.0) for i, a in enumerate("xyz")],
                        refs=[(0.0, "", "#999999")], height=160))
    cap = ("Body torques tau (eq. 35) per axis, every run in its colour: the logged flight's "
           "onboard command (tau logged) and each run's own command; last chart: a run's tau "
           "minus its logged tau, where it has one. Lines: mean per drawing bin; bands: "
           "min..max in the bin." if multi else
           "Body torques tau (eq. 35) per axis: logged command (grey, wide) and recomputed "
           "(dashed); last chart: recomputed - logged, all three axes on their own scale. "
           "Lines: mean per drawing bin; bands: min..max in the bin (RISE chatter shows as a "
           "band; zoom in for the samples).")
    return Panel("plot-torque", "Torque: commanded per run (body FRD)" if multi else
                 "Torque: logged vs recomputed (body FRD)", cap, charts, section="control",
                 wide=True, chart_cols=2)


MOTOR_NAMES = ("front-right", "back-right", "back-left", "front-left")


@panel
def panel_motors(ctx: Ctx) -> Panel:
    """Motor thrusts and saturation."""
    got = ctx.extras.get("mixer")
    mixer: Mapping[str, Any] = got if isinstance(got, Mapping) else {}
    tmax = mixer.get("motor_thrust_max", get(ctx.config, "vehicle.motor_thrust_max"))
    tmax = float(tmax) if isinstance(tmax, (int, float)) else float("nan")
    tmin = mixer.get("motor_thrust_min", get(ctx.config, "vehicle.motor_thrust_min"))
    tmin = float(tmin) if isinstance(tmin, (int, float)) else 0.0
    alloc = mixer.get("allocation")
    rec = _cache(motor_thrusts(alloc, "f", "tau"))
    logd = _cache(motor_thrusts(alloc, "f_log", "tau_log"))

    def direct(j: int) -> Getter:
        return lambda r: col(r.df, f"motor_{j}")

    def sat(j: int) -> Getter:
        def g(r: Run) -> np.ndarray | None:
            if "motor_saturated" in r.df.columns:  # the log's own flag (any motor)
                return col(r.df, "motor_saturated")
            T = rec(r)
            return None if T is None else np.asarray((T[:, j] < tmin) | (T[:, j] > tmax))
        return g

    multi = len(ctx.runs) > 1
    short = ("FR", "BR", "BL", "FL")
    charts = [Chart(f"T{j + 1} [N] ({short[j]})",
                    [Series(f"T{j + 1} from the {'run' if multi else 'recomputed'} wrench",
                            _pick(rec, j), C_BLUE),
                     Series(f"T{j + 1} from the logged wrench", _pick(logd, j), C_GREY,
                            dash=True, width=1.0),
                     Series(f"motor {j + 1} output (logged)", direct(j), C_GREEN)],
                    refs=[(tmin, "T min", C_DANGER), (tmax, "T max", C_DANGER)],
                    shades=[Shade("outside [T min, T max]", sat(j), C_DANGER)], height=150)
              for j in range(4)]
    missing = None
    if alloc is None and not any("motor_0" in r.df.columns for r in ctx.runs):
        missing = ("no motor outputs in the log and no mixer handed to the report (the replay "
                   "and the what-if pass the vehicle's quad-X allocation)")
    src = ("each run's commanded wrench (f, tau), in the run's colour" if multi else
           "the recomputed wrench (f, tau), and dashed from the logged one")
    return Panel("plot-motors", "Motor thrusts and saturation",
                 f"One chart per motor (small multiples, quad-X order: T1 front-right, T2 "
                 f"back-right, T3 back-left, T4 front-left): the thrust allocated "
                 f"from {src} by the simulator's quad-X mixer (quadlog.sim.plant.QuadXMixer: "
                 f"vehicle.arm_length, yaw_moment_coeff), and the logged motor output when the "
                 f"log has one. Red lines: the actuator range [motor_thrust_min = {tmin:g} N, "
                 f"motor_thrust_max = {tmax:g} N]; shaded where that motor is outside it "
                 f"(saturated).", charts, missing=missing, section="actuators", wide=True,
                 chart_cols=2)


@panel
def panel_cbf(ctx: Ctx) -> Panel:
    """Safety filter: h(s), QP slack and CBF activity."""
    def h_true(r: Run) -> np.ndarray | None:
        sz = col(r.df, "s_true_z")
        return None if sz is None else sz ** 2 - ctx.gamma_m ** 2

    return Panel("plot-cbf", "Safety filter: h(s), QP slack and CBF correction",
                 "Top: barrier h(s) = s_z^2 - gamma^2 (eq. 40), safe when >= 0. Middle: slack "
                 "B - A U_c of the QP constraint A U_c <= B of (43), in m^2/s^2 (0 when the "
                 "constraint is active). Bottom: size of the correction ||U_c - U||; shaded where "
                 "the CBF is active.",
                 [Chart("h [m^2]", [Series("h(s) estimate", c("h"), C_BLUE),
                                    Series("h(s) truth", h_true, C_TRUTH, dash=True, truth=True)],
                        refs=[(0.0, "h = 0", C_DANGER)]),
                  Chart("QP slack [m^2/s^2]", [Series("slack B - A U_c", c("qp_slack"),
                                                      C_GREEN)], height=170),
                  Chart("||U_c - U|| [m/s^2]", [Series("||U_c - U||", _norm_diff("U", "U_c"),
                                                       C_PURPLE)],
                        shades=[Shade("CBF active", c("cbf_active"), C_PURPLE)], height=170)],
                 section="safety")


@panel
def panel_top_view(ctx: Ctx) -> Panel:
    """Trajectories seen from above."""
    pid, title = "plot-top-view", "Trajectories from above (vehicle and target)"
    paths: list[tuple[str, np.ndarray, np.ndarray, str, bool]] = []
    relative = False
    for i, r in enumerate(ctx.runs):
        colour = RUN_COLOURS[i % len(RUN_COLOURS)] if len(ctx.runs) > 1 else C_BLUE
        px, py = col(r.df, "p_vehicle_x"), col(r.df, "p_vehicle_y")
        if px is not None and py is not None:
            paths.append((f"vehicle ({r.name})" if len(ctx.runs) > 1 else "vehicle", py, px,
                          colour, False))
            tx, ty = col(r.df, "p_target_x"), col(r.df, "p_target_y")
            if tx is not None and ty is not None and i == 0:
                paths.append(("target", ty, tx, C_RED, True))
        else:
            sx, sy = col(r.df, "s_x"), col(r.df, "s_y")
            if sx is not None and sy is not None:
                relative = True
                paths.append((f"s ({r.name})" if len(ctx.runs) > 1 else "s (estimate)", sy, sx,
                              colour, False))
    if not paths:
        return Panel(pid, title, "", missing="no vehicle positions p_vehicle_* (no mocap or "
                     "truth) and no relative position s_*", section="tracking")
    caption = ("World frame from mocap / truth seen from above: east (y_w) to the right, north "
               "(x_w) up for a ROS ENU world. Circle: start, square: end."
               if not relative else
               "No world positions in this log: the estimated relative position s seen from "
               "above, target fixed at the origin (s_y right, s_x up).")
    return Panel(pid, title, caption, html=_svg_paths(paths, relative), section="tracking")


def _svg_paths(paths: Sequence[tuple[str, np.ndarray, np.ndarray, str, bool]],
               relative: bool, size: int = 420) -> str:
    xs = np.concatenate([p[1][np.isfinite(p[1])] for p in paths])
    ys = np.concatenate([p[2][np.isfinite(p[2])] for p in paths])
    if relative:
        xs, ys = np.append(xs, 0.0), np.append(ys, 0.0)
    if not xs.size:
        return '<p class="note">no finite positions</p>'
    x0, x1, y0, y1 = float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())
    span = max(x1 - x0, y1 - y0, 1e-3) * 1.08
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    m = 40

    def px(x: np.ndarray) -> np.ndarray:
        return m + (x - cx + span / 2) / span * (size - 2 * m)

    def py(y: np.ndarray) -> np.ndarray:
        return size - m - (y - cy + span / 2) / span * (size - 2 * m)

    parts = [f'<svg class="topview" viewBox="0 0 {size} {size}" width="{size}" height="{size}" '
             'role="img" aria-label="trajectories from above">',
             f'<rect x="{m}" y="{m}" width="{size - 2 * m}" height="{size - 2 * m}" fill="none" '
             'stroke="#d1d9e0"/>']
    legend = []
    for k, (label, x, y, colour, dash) in enumerate(paths):
        ok = np.isfinite(x) & np.isfinite(y)
        if not ok.any():
            continue
        idx = np.flatnonzero(ok)
        idx = idx[:: max(1, len(idx) // 1500)]
        pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(px(x[idx]), py(y[idx]), strict=True))
        da = ' stroke-dasharray="5 3"' if dash else ""
        parts.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" '
                     f'stroke-width="1.4"{da}/>')
        a, b = px(x[idx[0]]), py(y[idx[0]])
        e, f = px(x[idx[-1]]), py(y[idx[-1]])
        parts.append(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="4" fill="{colour}"/>')
        parts.append(f'<rect x="{e - 4:.1f}" y="{f - 4:.1f}" width="8" height="8" '
                     f'fill="{colour}"/>')
        legend.append(f'<text x="{m + 4}" y="{m + 14 + 14 * k}" fill="{colour}" '
                      f'font-size="12">{escape(label)}</text>')
    if relative:
        parts.append(f'<text x="{px(np.array(0.0)):.1f}" y="{py(np.array(0.0)):.1f}" '
                     f'fill="{C_RED}" font-size="16" text-anchor="middle" '
                     'dominant-baseline="middle">\u2716</text>')
    xl = "s_y [m]" if relative else "east y_w [m]"
    yl = "s_x [m]" if relative else "north x_w [m]"
    parts.append(f'<text x="{size / 2}" y="{size - 8}" font-size="12" text-anchor="middle">'
                 f'{xl}: {x0:.2f} .. {x1:.2f}</text>')
    parts.append(f'<text x="12" y="{size / 2}" font-size="12" text-anchor="middle" '
                 f'transform="rotate(-90 12 {size / 2})">{yl}: {y0:.2f} .. {y1:.2f}</text>')
    parts.extend(legend)
    parts.append("</svg>")
    return "".join(parts)

