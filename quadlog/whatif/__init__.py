"""Closed-loop counterfactual replay of a logged flight (``quadlog whatif``).

:mod:`quadlog.whatif.reconstruct` (pure numpy/scipy) reconstructs the initial state, the
target's trajectory, the disturbances d_f and d_tau, the applied wrench and the flight
estimator's error from a log's streams; :mod:`quadlog.whatif.load` reads those streams with
bagio. Interface: docs/INTERFACES.md "What-if".
"""
