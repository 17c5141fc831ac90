"""Closed-loop simulator of the paper's scenarios that writes realistic flight logs.

``get_scenario(name_or_path)`` loads a scenario TOML, ``simulate(scenario, ...)`` runs the plant
(4a)-(4d) with the one ControllerStack, the sensors and the onboard estimator in closed loop
and returns a :class:`SimResult`; ``simulate_to_log(...)`` also writes the log (LogWriter).
``QuadXMixer`` / ``MotorLag`` are the motor model (pure numpy; docs/INTERFACES.md).
"""

from quadlog.sim.plant import MotorLag, QuadXMixer
from quadlog.sim.runner import SimResult, SimulationError, simulate, simulate_to_log
from quadlog.sim.scenario import (
    Scenario,
    get_scenario,
    list_scenarios,
    load_scenario,
    resolve_scenario,
)

__all__ = ["MotorLag", "QuadXMixer", "Scenario", "SimResult", "SimulationError", "get_scenario",
           "list_scenarios", "load_scenario", "resolve_scenario", "simulate", "simulate_to_log"]
