"""What the verdicts judge against: the user's ``[requirements]`` (gamma, the observer's
constants), apart from the parameters of the controller that flew.

    req = Requirements.of(cfg)      # cfg.requirements, with cfg.controller's as the flown values
    req.gamma_m                     # 0.7: safety judges |s_z| >= this
    req.gamma_text()                # "gamma 0.7 m; the flight's controller used 0.3 m"

The requirements come from the user's side (flags, ``-c`` files, the defaults: the paper's
values) and never from a log (quadlog.replay.configs.FLIGHT_SECTIONS): a log whose controller
used gamma 0.3 m and observer bounds of 1000 changes no command with the CBF off, and must not
turn safety and observer_bound from fail to pass. Pure.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class Requirements:
    """The judged thresholds and the flown controller's values of the same quantities."""

    gamma_m: float = 0.7
    eta_err0_bound: float = 4.0
    eta_dot_bound: float = 5.0
    #: the flown controller's controller.gamma / eta_err0_bound / eta_dot_bound (None: unknown)
    flown_gamma_m: float | None = None
    flown_eta_err0_bound: float | None = None
    flown_eta_dot_bound: float | None = None

    @classmethod
    def of(cls, cfg: Any) -> Requirements:
        """From a Config: its ``[requirements]`` judged, its ``[controller]`` flown."""
        r, c = cfg.requirements, cfg.controller
        return cls(float(r.gamma_m), float(r.eta_err0_bound), float(r.eta_dot_bound),
                   float(c.gamma), float(c.eta_err0_bound), float(c.eta_dot_bound))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> Requirements | None:
        """From summary.json's ``requirements`` section (None when absent or malformed)."""
        if not isinstance(d, Mapping):
            return None
        vals: dict[str, Any] = {}
        try:
            for k in cls.__dataclass_fields__:
                if d.get(k) is not None:
                    vals[k] = float(d[k])
            return cls(**vals)
        except (TypeError, ValueError):
            return None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def gamma_differs(self) -> bool:
        return self.flown_gamma_m is not None and self.flown_gamma_m != self.gamma_m

    def observer_differs(self) -> bool:
        return ((self.flown_eta_err0_bound is not None
                 and self.flown_eta_err0_bound != self.eta_err0_bound)
                or (self.flown_eta_dot_bound is not None
                    and self.flown_eta_dot_bound != self.eta_dot_bound))

    def gamma_text(self) -> str:
        """"gamma 0.7 m", with "; the flight's controller used 0.3 m" when that differs."""
        text = f"gamma {self.gamma_m:g} m"
        if self.gamma_differs():
            text = (f"judged at {text}; the flight's controller used {self.flown_gamma_m:g} m")
        return text

    def observer_text(self) -> str:
        """The observer constants judged, and the flown ones when they differ ("" else)."""
        if not self.observer_differs():
            return ""
        return (f"judged at ||e_eta(0)|| <= {self.eta_err0_bound:g} m/s^2, ||d eta_f/dt|| <= "
                f"{self.eta_dot_bound:g} m/s^3; the flight's controller used "
                f"{self.flown_eta_err0_bound:g} and {self.flown_eta_dot_bound:g}")


__all__ = ["Requirements"]
