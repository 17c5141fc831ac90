"""The inertial side of a logged flight, shared by the what-if reconstruction
(quadlog.whatif.reconstruct) and the replay's mocap clock fit (quadlog.estimation.mocap_clock):
the wrench that acted (:class:`AppliedWrench`) and the IMU's world acceleration integrated once
and twice on a grid (:class:`InertialModel`), against which mocap positions are fitted.

Pure numpy / scipy; every formula in docs/equations.md, section "What-if reconstruction".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


class AppliedWrench:
    """The wrench (f, tau) acting on the plant as a function of time: each setpoint w_j (4,)
    held from its stamp c_j (zero-order hold, the simulator's rule: a command stamped t acts
    from t on), optionally through a first-order motor lag of time constant ``lag_s`` (the
    lag of each motor is linear and the same for all, so the wrench obeys w' = (w_sp - w)/lag).
    Before the first stamp: ``w_pre`` (hover m g, no torque, as the simulator holds).

    Times are float seconds on one clock (the reconstruction's: seconds from a base stamp).
    """

    def __init__(self, c: np.ndarray, w: np.ndarray, w_pre: Sequence[float],
                 lag_s: float = 0.0) -> None:
        self.c = np.asarray(c, dtype=float)
        self.w = np.asarray(w, dtype=float).reshape(-1, 4)
        self.w_pre = np.asarray(w_pre, dtype=float)
        self.lag = float(lag_s)
        n = len(self.c)
        dc = np.diff(self.c)
        # y_j: the acting wrench at c_j (continuous with lag; = w_j from c_j on without)
        y = np.empty((n, 4))
        if self.lag > 0:
            y[0] = self.w_pre
            dec = np.exp(-dc / self.lag)
            for j in range(n - 1):
                y[j + 1] = self.w[j] + (y[j] - self.w[j]) * dec[j]
        else:
            y[:] = self.w
        self.y = y
        # F_j: integral of the acting wrench from c_0 to c_j
        F = np.zeros((n, 4))
        if n > 1:
            F[1:] = np.cumsum(self._seg_integral(np.arange(n - 1), dc), axis=0)
        self.F = F

    def _seg_integral(self, j: np.ndarray, dt: np.ndarray) -> np.ndarray:
        dt = np.asarray(dt, dtype=float)[:, None]
        w = self.w[j]
        if self.lag > 0:
            return w * dt + (self.y[j] - w) * self.lag * (1.0 - np.exp(-dt / self.lag))
        return w * dt

    def before(self, t: np.ndarray) -> np.ndarray:
        """(M, 4) the wrench acting just before t (left limit: commands stamped < t)."""
        t = np.asarray(t, dtype=float)
        j = np.searchsorted(self.c, t, side="left") - 1
        out = np.empty((len(t), 4))
        pre = j < 0
        out[pre] = self.w_pre
        jj = j[~pre]
        if self.lag > 0:
            dt = (t[~pre] - self.c[jj])[:, None]
            out[~pre] = self.w[jj] + (self.y[jj] - self.w[jj]) * np.exp(-dt / self.lag)
        else:
            out[~pre] = self.w[jj]
        return out

    def integral(self, t: np.ndarray) -> np.ndarray:
        """(M, 4) the integral of the acting wrench from c_0 to t (negative before c_0)."""
        t = np.asarray(t, dtype=float)
        j = np.searchsorted(self.c, t, side="right") - 1
        out = np.empty((len(t), 4))
        pre = j < 0
        out[pre] = self.w_pre[None, :] * (t[pre] - self.c[0])[:, None]
        jj = j[~pre]
        out[~pre] = self.F[jj] + self._seg_integral(jj, t[~pre] - self.c[jj])
        return out

    def step_means(self) -> np.ndarray:
        """(N, 4) the mean acting wrench over each command period [c_j, c_j+1) (the last
        period: its setpoint's value at c_N, the period is unknown)."""
        n = len(self.c)
        out = self.y.copy() if self.lag > 0 else self.w.copy()
        if n > 1:
            dc = np.diff(self.c)
            out[:-1] = self._seg_integral(np.arange(n - 1), dc) / dc[:, None]
        return out



def slerp(t: np.ndarray, R: np.ndarray, tq: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    if len(t) == 1:
        return np.repeat(R[:1], len(tq), axis=0)
    sl = Slerp(t, Rotation.from_matrix(R))
    return np.asarray(sl(np.clip(tq, t[0], t[-1])).as_matrix())



class Lerp:
    """Linear interpolation from the sorted grid ``xp`` at the points ``x``, for any number of
    columns at once: np.interp's rule (linear between the grid points, the end values held
    outside), with the search and the weights computed once (np.interp column by column
    searched again for each of the 9 + 3 columns of each least-squares fit)."""

    def __init__(self, xp: np.ndarray, x: np.ndarray) -> None:
        xp = np.asarray(xp, dtype=float)
        x = np.asarray(x, dtype=float)
        if len(xp) < 2:
            self.j = np.zeros(len(x), dtype=np.intp)
            self.w = np.zeros(len(x))
            return
        j = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
        self.j = j
        self.w = np.clip((x - xp[j]) / (xp[j + 1] - xp[j]), 0.0, 1.0)

    def __call__(self, F: np.ndarray) -> np.ndarray:
        """(len(x), k) values of the (len(xp), k) (or (len(xp), ...)) samples F."""
        F2 = np.asarray(F, dtype=float).reshape(F.shape[0], -1)
        j = self.j
        if F2.shape[0] < 2:
            return F2[j]
        w = self.w[:, None]
        return (1.0 - w) * F2[j] + w * F2[j + 1]  # exact at both ends of an interval


def interp3(tq: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(tq, t, x[:, i]) for i in range(x.shape[1])])



@dataclass
class InertialModel:
    """The position a vehicle's IMU predicts, up to the constants a fit to mocap supplies.

    By (4a)-(4b) p(t) = p0 + v0 t + P(t) - M(t) b_a, with P the double integral of
    g e3 + d_f - (f/m) R e3 (d_f the raw d_f = R a_imu + (f/m) R e3 at the IMU stamps, before
    the accelerometer bias; the thrust term with the applied thrust's exact zero-order hold,
    whose steps fall between IMU samples) and M the double integral of R (the bias b_a is
    constant in the body). V and MV are the single integrals. All on the grid G (the IMU
    stamps and the command stamps between them) [s, the reconstruction's clock]."""

    G: np.ndarray
    P: np.ndarray  # (len(G), 3)
    V: np.ndarray  # (len(G), 3)
    MP: np.ndarray  # (len(G), 9): the double integral of R, row-major
    MV: np.ndarray  # (len(G), 9)

    @classmethod
    def build(cls, tk: np.ndarray, d_f_raw: np.ndarray, Rk: np.ndarray,
              wrench: AppliedWrench, m: float, g: float, span: tuple[float, float]
              ) -> InertialModel:
        """From the raw d_f and the IMU attitude at the IMU stamps ``tk`` (within ``span``)."""
        G = np.union1d(tk, wrench.c[(wrench.c >= span[0]) & (wrench.c <= span[1])])
        dG = np.diff(G)[:, None]
        f_mean = np.diff(wrench.integral(G)[:, 0]) / dG[:, 0]
        RG = slerp(tk, Rk, G)
        df = interp3(G, tk, d_f_raw)
        a_mean = 0.5 * (df[1:] + df[:-1]) - (f_mean / m)[:, None] * 0.5 * (RG[1:, :, 2]
                                                                           + RG[:-1, :, 2])
        a_mean[:, 2] += g

        def integ2(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """(single, double) cumulative integrals on G of a (len(G)-1, k) interval mean."""
            V = np.zeros((len(G), x.shape[1]))
            V[1:] = np.cumsum(x * dG, axis=0)
            P = np.zeros_like(V)
            P[1:] = np.cumsum(0.5 * (V[1:] + V[:-1]) * dG, axis=0)
            return V, P

        V, P = integ2(a_mean)
        MV, MP = integ2(0.5 * (RG[1:] + RG[:-1]).reshape(-1, 9))
        return cls(G, P, V, MP, MV)

    def design(self, tm: np.ndarray, L: Lerp | None = None
               ) -> tuple[np.ndarray, np.ndarray, Lerp]:
        """(A (n, 3, 9), P at tm (n, 3), L): the regressors of p0, v0, b_a at the mocap times
        ``tm`` (p - P = p0 + v0 (t - tm[0]) - M b_a) and the interpolation used."""
        L = L if L is not None else Lerp(self.G, tm)
        n = len(tm)
        A = np.zeros((n, 3, 9))
        A[:, :, 0:3] = np.eye(3)
        A[:, :, 3:6] = np.eye(3)[None] * (tm - tm[0])[:, None, None]
        A[:, :, 6:9] = -L(self.MP).reshape(-1, 3, 3)
        return A, L(self.P), L

    def velocity(self, L: Lerp, v0: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(n, 3) the fitted velocity v0 + V - MV b_a at the points of ``L``."""
        return v0 + L(self.V) - L(self.MV).reshape(-1, 3, 3) @ b

    def span(self) -> tuple[float, float]:
        return float(self.G[0]), float(self.G[-1])

    def with_bias(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P - M b_a, V - MV b_a) on G."""
        return (self.P - self.MP.reshape(-1, 3, 3) @ b, self.V - self.MV.reshape(-1, 3, 3) @ b)


def lstsq_fit(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares of the stacked (n, 3, k) regressors on the (n, 3) data."""
    k = A.shape[2]
    sol, *_ = np.linalg.lstsq(A.reshape(-1, k), y.reshape(-1), rcond=None)
    return np.asarray(sol)


__all__ = ["AppliedWrench", "InertialModel", "Lerp", "interp3", "lstsq_fit", "slerp"]
