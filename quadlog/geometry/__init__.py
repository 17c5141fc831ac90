"""Geometry on SO(3) and frame conventions. Pure numpy: no I/O libraries here."""

from quadlog.geometry.so3 import (  # noqa: F401
    T_B,
    T_W,
    C_inv_right_jacobian,
    R_enu_flu_to_ned_frd,
    R_ned_frd_to_enu_flu,
    enu_to_ned,
    exp_so3,
    flu_to_frd,
    frd_to_flu,
    hat,
    log_so3,
    matrix_to_quat_wxyz,
    matrix_to_quat_xyzw,
    ned_to_enu,
    project_to_so3,
    quat_wxyz_to_matrix,
    quat_xyzw_to_matrix,
    slerp_so3,
    vee,
)
