"""Geometry on SO(3) and frame conventions. Pure numpy: no I/O libraries here."""

from quadlog.geometry.so3 import (  # noqa: F401
    C_inv_right_jacobian,
    T_B,
    T_W,
    exp_so3,
    hat,
    log_so3,
    matrix_to_quat_wxyz,
    matrix_to_quat_xyzw,
    project_to_so3,
    quat_wxyz_to_matrix,
    quat_xyzw_to_matrix,
    R_enu_flu_to_ned_frd,
    R_ned_frd_to_enu_flu,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    slerp_so3,
    vee,
)
