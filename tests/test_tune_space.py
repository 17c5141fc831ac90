"""quadlog tune's inputs: SPACE.toml and the objective spec, refused with one line (exit 2)
before any flight flies; the objective's normalisation, its robust combination and the
Pareto front against independent computations."""

from __future__ import annotations

import itertools
import random

import pytest

from quadlog.errors import ConfigError, UsageError
from quadlog.tune.objective import (
    DEFAULT_SPEC,
    FrontPoint,
    pareto_front,
    parse_objective,
)
from quadlog.tune.space import load_space, parse_space, requirement_keys, unit_to_value


def _space(tmp_path, body: str, **kw):
    p = tmp_path / "space.toml"
    p.write_text(body)
    return load_space(p, **kw)


def test_a_space_of_ranges_log_ranges_choices_and_integers(tmp_path):
    sp = _space(tmp_path, '[space]\n"controller.kp" = { low = 0.4, high = 1.6 }\n'
                          '"controller.alpha" = { low = 1.0, high = 20.0, log = true }\n'
                          '"controller.cbf" = { choices = [true, false] }\n'
                          '"controller.exact_substeps" = { low = 1, high = 8 }\n')
    kp, alpha, cbf, sub = sp.params
    assert (kp.low, kp.high, kp.log, kp.integer) == (0.4, 1.6, False, False)
    assert alpha.log and cbf.choices == (True, False) and sub.integer
    assert sp.overrides({"controller.kp": 1.0, "controller.alpha": 2.0, "controller.cbf": False,
                         "controller.exact_substeps": 3}) == {
        "controller": {"kp": 1.0, "alpha": 2.0, "cbf": False, "exact_substeps": 3}}
    # the unit cube of differential evolution: ends, log scale, equal shares of the choices
    assert unit_to_value(alpha, 0.0) == pytest.approx(1.0)
    assert unit_to_value(alpha, 0.5) == pytest.approx(20.0 ** 0.5)
    assert unit_to_value(alpha, 1.0) == pytest.approx(20.0)
    assert [unit_to_value(cbf, u) for u in (0.0, 0.49, 0.5, 1.0)] == [True, True, False, False]
    assert unit_to_value(sub, 0.5) in (4, 5) and isinstance(unit_to_value(sub, 0.5), int)


@pytest.mark.parametrize("body, words", [
    ('[space]\n"controller.kpp" = { low = 0.4, high = 1.6 }\n', ["unknown key", "controller.kp"]),
    ('[space]\n"controler.kp" = { low = 0.4, high = 1.6 }\n', ["unknown section", "controller"]),
    ('[space]\n"controller.kp" = { low = 1.6, high = 0.4 }\n', ["empty or reversed"]),
    ('[space]\n"controller.kp" = { low = 1.0, high = 1.0 }\n', ["empty or reversed"]),
    ('[space]\n"controller.kp" = { low = 0.0, high = 1.0 }\n', ["low", "out of range"]),
    ('[space]\n"controller.kp" = { low = 0.4 }\n', ["needs both low and high"]),
    ('[space]\n"controller.kp" = { lo = 0.4, high = 1 }\n', ["unknown field", "'low'"]),
    ('[space]\n"controller.cbf" = { choices = [] }\n', ["non-empty"]),
    ('[space]\n"controller.cbf" = { choices = [true, true] }\n', ["repeat"]),
    ('[space]\n"controller.qp_solver" = { choices = ["osqp", "magic"] }\n', ["magic"]),
    ('[space]\n"controller.cbf" = { low = 0, high = 1 }\n', ["number key", "choices"]),
    ('[space]\n"controller.kp" = { low = -1.0, high = 1.0, log = true }\n', ["out of range"]),
    ('[space]\n"controller.beta" = { low = 0.0, high = 1.0, log = true }\n', ["low > 0"]),
    ('[space]\n"vehicle.m" = { low = 1.0, high = 2.0 }\n', ["only the controller"]),
    ('[space]\n"kp" = { low = 1.0, high = 2.0 }\n', ["section.key"]),
    ('[space]\n', ["no [space] table"]),
    ('[spaces]\n"controller.kp" = { low = 1.0, high = 2.0 }\n', ["unknown table"]),
])
def test_bad_spaces_are_refused_naming_the_file_and_the_entry(tmp_path, body, words):
    with pytest.raises(ConfigError) as ei:
        _space(tmp_path, body)
    msg = str(ei.value)
    assert msg.startswith(str(tmp_path / "space.toml")) and "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_requirement_keys_need_search_requirements(tmp_path):
    key = sorted(requirement_keys())[0]
    sec, name = key.split(".")
    body = f'[space]\n"{key}" = {{ low = 0.5, high = 0.9 }}\n'
    with pytest.raises(ConfigError, match="requirement.*--search-requirements"):
        _space(tmp_path, body)
    sp = _space(tmp_path, body, search_requirements=True)
    assert sp.keys == [key]


def test_a_missing_space_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such space file"):
        load_space(tmp_path / "nope.toml")


def test_parse_space_from_a_dict_names_its_source():
    with pytest.raises(ConfigError, match="^S.toml: "):
        parse_space({"space": {"controller.kp": {"low": 2, "high": 1}}}, "S.toml")


# ---------------------------------------------------------------------------------------------
# objective


def test_objective_spec_and_its_errors():
    o = parse_objective(None)
    assert o.spec == DEFAULT_SPEC and dict(o.weights) == {"steady_rmse": 1.0, "settling": 0.5}
    o = parse_objective("steady_rmse=1,settling=0.5,energy=0.1", "mean")
    assert dict(o.weights) == {"steady_rmse": 1.0, "settling": 0.5, "energy": 0.1}
    assert parse_objective("tracking.settling_time_s").weights == (("settling", 1.0),)
    for bad, words in (("steady_rmse=0", "> 0"), ("speed=1", "unknown figure"),
                       ("steady_rmse=x", "number"), ("rmse,rmse", "twice"),
                       ("rmse,,settling", "empty")):
        with pytest.raises(UsageError, match=words):
            parse_objective(bad)
    with pytest.raises(UsageError, match="--robust"):
        parse_objective("rmse", "best")


def test_normalised_by_the_baseline_on_the_same_flight():
    o = parse_objective("steady_rmse=1,settling=0.5")
    base = {"tracking.steady_position_rmse_m": 0.2, "tracking.settling_time_s": 4.0,
            "duration_s": 10.0}
    norm, notes = o.normalisers(base)
    assert norm == {"steady_rmse": 0.2, "settling": 4.0} and not notes
    # the baseline scores the sum of the weights; halving every figure halves the score
    assert o.flight_score(base, norm) == pytest.approx(1.5) == o.baseline_value
    half = {"tracking.steady_position_rmse_m": 0.1, "tracking.settling_time_s": 2.0}
    assert o.flight_score(half, norm) == pytest.approx(0.75)
    # 0.05/0.2 + 0.5 * 6/4 = 1.0
    mixed = {"tracking.steady_position_rmse_m": 0.05, "tracking.settling_time_s": 6.0}
    assert o.flight_score(mixed, norm) == pytest.approx(1.0)
    assert o.flight_score({"tracking.steady_position_rmse_m": 0.1}, norm) is None
    # a baseline that never settles: the settling time is normalised by the duration, the
    # steady RMSE (after settling) is left out, and both are said
    norm2, notes2 = o.normalisers({"tracking.steady_position_rmse_m": None,
                                   "tracking.settling_time_s": None, "duration_s": 10.0})
    assert norm2 == {"settling": 10.0} and len(notes2) == 2
    assert o.flight_score(half, norm2) == pytest.approx(0.5 * 2.0 / 10.0)
    # ... and a run that does not settle counts the whole flight
    assert o.flight_score({"tracking.settling_time_s": None, "duration_s": 10.0},
                          norm2) == pytest.approx(0.5)


def test_robust_worst_and_mean():
    assert parse_objective("rmse", "worst").combine([0.5, 1.2, 0.9]) == 1.2
    assert parse_objective("rmse", "mean").combine([0.5, 1.2, 0.9]) == pytest.approx(2.6 / 3)
    assert parse_objective("rmse").combine([0.5, None]) is None


def test_pareto_front_against_brute_force():
    rnd = random.Random(4)
    for _ in range(30):
        pts = [FrontPoint(i, rnd.choice([0.0, 0.1, 0.2, rnd.random()]),
                          rnd.choice([1.0, 0.5, rnd.random()])) for i in range(25)]

        def dominated(p, q):  # q dominates p
            return (q.clearance_m >= p.clearance_m and q.objective <= p.objective
                    and (q.clearance_m > p.clearance_m or q.objective < p.objective))

        expect = {p.trial for p in pts if not any(dominated(p, q) for q in pts)}
        front = pareto_front(pts)
        got = {p.trial for p in front}
        # equal points: one of them stands for all
        assert got <= expect
        by = {p.trial: p for p in pts}
        for n in expect - got:
            assert any(q.clearance_m == by[n].clearance_m and q.objective == by[n].objective
                       for q in front)
        for a, b in itertools.pairwise(front):
            assert a.objective <= b.objective and a.clearance_m < b.clearance_m
