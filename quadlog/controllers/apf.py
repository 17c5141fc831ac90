"""Artificial-potential-field (APF) baseline for the paper's Simulation C (its reference [18]).

Choice (ERRATA "The paper's scenarios" leaves it open): Khatib's repulsive potential on the
relative altitude rho = |e3^T s| = |s_z| [m],

    U_rep(rho) = 0.5 k (1/rho - 1/rho0)^2   for rho < rho0,   0 otherwise,

with k = ``controller.apf_gain`` [m^4/s^2] and rho0 = ``controller.apf_influence`` [m]
(> gamma). Its negative gradient with respect to s_z is added to the nominal command U (23)
along the altitude axis only:

    a_rep = -dU_rep/ds_z = k (1/rho - 1/rho0) / rho^2 * sign(s_z)

In the paper's frames (z down) a vehicle above the target has s_z < 0, so a_rep < 0 pushes it
up, away from the target. sign(0) is taken as -1 (escape upwards) and rho is floored at
``RHO_MIN`` so that the command stays finite; unlike the CBF, nothing bounds how close the
vehicle gets, which is the point of the comparison.
"""

from __future__ import annotations

#: smallest altitude [m] used in the potential (keeps the command finite at rho -> 0)
RHO_MIN = 1e-3


def apf_accel_z(s_z: float, gain: float, influence: float) -> float:
    """Repulsive acceleration [m/s^2] along world z to add to U_z, given s_z [m]."""
    rho = -s_z if s_z < 0.0 else s_z
    if rho >= influence:
        return 0.0
    if rho < RHO_MIN:
        rho = RHO_MIN
    a = gain * (1.0 / rho - 1.0 / influence) / (rho * rho)
    return a if s_z > 0.0 else -a
