"""SO(3) maps, C(e_R), quaternions and frame conversions, checked against their definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from quadlog.controllers import _f3
from quadlog.geometry import so3

finite = st.floats(-1.0, 1.0, allow_nan=False)
unit_vec = st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 1e-3).map(
    lambda v: np.array(v) / np.linalg.norm(v))


@st.composite
def rotvec(draw, max_angle=math.pi):
    axis = draw(unit_vec)
    angle = draw(st.floats(0.0, max_angle, allow_nan=False))
    return axis * angle


@st.composite
def near_pi_rotvec(draw):
    axis = draw(unit_vec)
    eps = draw(st.one_of(st.just(0.0), st.floats(0.0, 2e-2), st.floats(0.0, 1e-7)))
    return axis * (math.pi - eps)


def test_hat_vee_cross() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        x, y = rng.standard_normal(3), rng.standard_normal(3)
        np.testing.assert_allclose(so3.hat(x) @ y, np.cross(x, y), atol=1e-14)
        np.testing.assert_allclose(so3.vee(so3.hat(x)), x, atol=1e-15)
        assert np.allclose(so3.hat(x), -so3.hat(x).T)


@settings(max_examples=300, deadline=None)
@given(rotvec())
def test_exp_is_a_rotation_and_matches_scipy(v: np.ndarray) -> None:
    R = so3.exp_so3(v)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R, Rotation.from_rotvec(v).as_matrix(), atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.one_of(rotvec(), near_pi_rotvec()))
def test_exp_log_is_identity_including_near_pi(v: np.ndarray) -> None:
    R = so3.exp_so3(v)
    w = so3.log_so3(R)
    assert np.linalg.norm(w) <= math.pi + 1e-12
    np.testing.assert_allclose(so3.exp_so3(w), R, atol=1e-9)
    # the float hot-path version agrees
    wf = np.array(_f3.log_so3(tuple(R.ravel())))
    np.testing.assert_allclose(so3.exp_so3(wf), R, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(rotvec(max_angle=math.pi - 1e-6))
def test_log_exp_is_identity_below_pi(v: np.ndarray) -> None:
    R = so3.exp_so3(v)
    np.testing.assert_allclose(so3.log_so3(R), v, atol=1e-8)
    np.testing.assert_allclose(_f3.log_so3(tuple(R.ravel())), v, atol=1e-8)


def test_log_small_angles_and_identity() -> None:
    assert np.all(so3.log_so3(np.eye(3)) == 0.0)
    for th in (1e-12, 1e-8, 1e-5, 9.9e-5, 1.01e-4, 1e-3):
        v = th * np.array([0.6, -0.8, 0.0])
        np.testing.assert_allclose(so3.log_so3(so3.exp_so3(v)), v, rtol=1e-9, atol=1e-20)


def test_log_stack_shape() -> None:
    rng = np.random.default_rng(1)
    V = rng.standard_normal((5, 4, 3))
    V = V / np.linalg.norm(V, axis=-1, keepdims=True) * 2.0
    np.testing.assert_allclose(so3.log_so3(so3.exp_so3(V)), V, atol=1e-10)


def _central_diff(fun, t, h):
    return (fun(t + h) - fun(t - h)) / (2 * h)


def test_C_is_the_derivative_of_log_along_a_trajectory() -> None:
    """ERRATA (31): d/dt Log(R_e) = C(e_R) R_e^T e_Omega, with R' = R Omega^,
    R_d' = R_d Omega_d^, R_e = R^T R_d, e_Omega = R_e Omega_d - Omega."""
    rng = np.random.default_rng(2)
    n_checked = 0
    worst_printed = 0.0
    for _ in range(200):
        R0 = so3.exp_so3(rng.uniform(-2, 2, 3))
        Rd0 = so3.exp_so3(rng.uniform(-2, 2, 3))
        Om, Om_d = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        R = lambda t: R0 @ so3.exp_so3(t * Om)          # noqa: B023 - constant body rate
        Rd = lambda t: Rd0 @ so3.exp_so3(t * Om_d)      # noqa: B023
        Re = lambda t: R(t).T @ Rd(t)                   # noqa: B023
        t = rng.uniform(0, 1)
        e_R = so3.log_so3(Re(t))
        if np.linalg.norm(e_R) > math.pi - 0.2:         # Log jumps at pi: stay away
            continue
        d_num = _central_diff(lambda tt: so3.log_so3(Re(tt)), t, 1e-5)  # noqa: B023
        e_O = Re(t) @ Om_d - Om
        d_exact = so3.C_inv_right_jacobian(e_R) @ Re(t).T @ e_O
        np.testing.assert_allclose(d_num, d_exact, atol=2e-7 * (1 + np.linalg.norm(d_exact)))
        worst_printed = max(worst_printed,
                            np.linalg.norm(so3.C_inv_right_jacobian(e_R) @ e_O - d_num))
        # the hot-path C(e) v agrees with the matrix form
        np.testing.assert_allclose(_f3.C_times(tuple(e_R), tuple(e_O)),
                                   so3.C_inv_right_jacobian(e_R) @ e_O, atol=1e-12)
        n_checked += 1
    assert n_checked > 100
    # the printed (31), C(e_R) e_Omega, is not the derivative in general
    assert worst_printed > 0.1


def test_C_series_is_continuous_at_the_switch() -> None:
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    lo = so3.C_inv_right_jacobian(axis * (so3.SMALL_ANGLE * (1 - 1e-9)))
    hi = so3.C_inv_right_jacobian(axis * (so3.SMALL_ANGLE * (1 + 1e-9)))
    np.testing.assert_allclose(lo, hi, atol=1e-12)
    np.testing.assert_allclose(so3.C_inv_right_jacobian(np.zeros(3)), np.eye(3))
    # C is the inverse of the right Jacobian J_r(e) = I - (1-cos)/th^2 e^ + (th-sin)/th^3 e^2
    e = np.array([0.3, -1.1, 0.7])
    th = np.linalg.norm(e)
    K = so3.hat(e)
    Jr = np.eye(3) - (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * K @ K
    np.testing.assert_allclose(so3.C_inv_right_jacobian(e) @ Jr, np.eye(3), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.one_of(rotvec(), near_pi_rotvec()))
def test_quaternion_round_trips_both_orders(v: np.ndarray) -> None:
    R = so3.exp_so3(v)
    q = so3.matrix_to_quat_xyzw(R)
    assert q[3] >= 0.0
    np.testing.assert_allclose(so3.quat_xyzw_to_matrix(q), R, atol=1e-12)
    q_ref = Rotation.from_matrix(R).as_quat()               # scipy: xyzw
    assert min(np.abs(q - q_ref).max(), np.abs(q + q_ref).max()) < 1e-9
    qw = so3.matrix_to_quat_wxyz(R)
    np.testing.assert_allclose(qw, np.r_[q[3], q[:3]])
    np.testing.assert_allclose(so3.quat_wxyz_to_matrix(qw), R, atol=1e-12)
    # quaternion -> matrix -> quaternion (q and -q are the same rotation)
    q2 = so3.matrix_to_quat_xyzw(so3.quat_xyzw_to_matrix(-q))
    np.testing.assert_allclose(q2, q, atol=1e-12)


def test_stacked_quaternions_are_those_of_one_at_a_time() -> None:
    """A stack of attitudes (the overlay's every replay step) is converted as arrays, to the
    bit what one matrix at a time gives, in each of Shepperd's four branches (half turns about
    x, y, z put the pivot on the diagonal) and for a non-finite matrix (all NaN)."""
    rng = np.random.default_rng(7)
    R = np.concatenate([so3.exp_so3(rng.normal(0, 2.0, (400, 3))),
                        np.diag([1.0, -1.0, -1.0])[None], np.diag([-1.0, 1.0, -1.0])[None],
                        np.diag([-1.0, -1.0, 1.0])[None], np.eye(3)[None],
                        so3.exp_so3(np.array([[np.pi - 1e-9, 0, 0], [0, np.pi, 0]])),
                        np.full((1, 3, 3), np.nan)])
    one = np.array([so3.matrix_to_quat_xyzw(m) for m in R])
    stacked = so3.matrix_to_quat_xyzw(R)
    assert np.array_equal(stacked, one, equal_nan=True)
    assert np.isnan(stacked[-1]).all() and (stacked[:-1, 3] >= 0).all()
    assert so3.matrix_to_quat_xyzw(R[:405].reshape(3, 135, 3, 3)).shape == (3, 135, 4)


def test_quaternion_rejects_zero() -> None:
    with pytest.raises(ValueError):
        so3.quat_xyzw_to_matrix(np.zeros(4))


def test_enu_ned_flu_frd_are_involutions_and_map_gravity_and_up() -> None:
    rng = np.random.default_rng(3)
    v = rng.standard_normal((10, 3))
    np.testing.assert_array_equal(so3.enu_to_ned(so3.enu_to_ned(v)), v)
    np.testing.assert_array_equal(so3.flu_to_frd(so3.flu_to_frd(v)), v)
    g = 9.81
    np.testing.assert_array_equal(so3.enu_to_ned([0.0, 0.0, -g]), [0.0, 0.0, g])   # gravity down
    np.testing.assert_array_equal(so3.enu_to_ned([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])  # up
    np.testing.assert_array_equal(so3.enu_to_ned([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])   # east
    np.testing.assert_array_equal(so3.enu_to_ned([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0])   # north
    np.testing.assert_array_equal(so3.flu_to_frd([0.0, 1.0, 0.0]), [0.0, -1.0, 0.0])  # left
    np.testing.assert_array_equal(so3.flu_to_frd([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])  # up
    for _ in range(20):
        R_enu = so3.exp_so3(rng.uniform(-3, 3, 3))
        R_ned = so3.R_enu_flu_to_ned_frd(R_enu)
        assert np.linalg.det(R_ned) == pytest.approx(1.0)
        np.testing.assert_allclose(so3.R_ned_frd_to_enu_flu(R_ned), R_enu, atol=1e-15)
        b = rng.standard_normal(3)
        np.testing.assert_allclose(R_ned @ so3.flu_to_frd(b), so3.enu_to_ned(R_enu @ b),
                                   atol=1e-12)
    # level ENU/FLU hover = level NED/FRD hover; body thrust axis -z_FRD points up
    np.testing.assert_array_equal(so3.R_enu_flu_to_ned_frd(np.eye(3)) @ [0, 0, -1.0],
                                  [0.0, 0.0, -1.0])


def test_project_to_so3() -> None:
    rng = np.random.default_rng(4)
    R = so3.exp_so3(rng.uniform(-2, 2, 3))
    P = so3.project_to_so3(R + 1e-4 * rng.standard_normal((3, 3)))
    np.testing.assert_allclose(P @ P.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(P) == pytest.approx(1.0)
    np.testing.assert_allclose(P, R, atol=1e-3)
