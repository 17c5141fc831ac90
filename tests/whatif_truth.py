"""Re-flight inputs built from a simulator run's own truth (tests of the re-flight that do not
depend on the reconstruction): the scenario's DisturbanceModel, target motion and initial state
are exactly known there, and the flight's estimation error is the logged estimate minus truth."""

from __future__ import annotations

import math

import numpy as np

from quadlog.sim.disturbances import DisturbanceModel, TargetMotion
from quadlog.sim.plant import rpy_to_R
from quadlog.sim.runner import SimResult, _streams
from quadlog.whatif.reflight import ReflightInputs


def inputs_from_sim(res: SimResult) -> ReflightInputs:
    sc = res.scenario
    t = res.t_s
    assert t[0] == 0.0  # the first command at t = 0: the state there is the initial state
    target = TargetMotion(sc.target, sc.initial.target_p)
    dist = DisturbanceModel(sc.disturbance, sc.config.vehicle.m, _streams(res.seed)["gust"])
    ini = sc.initial
    return ReflightInputs(
        stamps_ns=res.stamp_ns, p0=np.array(ini.p), v0=np.array(ini.v),
        R0=rpy_to_R(*(math.radians(a) for a in ini.rpy_deg)), omega0=np.array(ini.omega),
        p_t=res.p_t, v_t=np.array([target.velocity(x) for x in t]), dist=dist.eval,
        dist_time_only=dist.time_only, s_err=res.s - res.s_true, e_v_err=res.e_v - res.e_v_true,
        R_t=np.array([target.R(x) for x in t]))
