"""Closed-loop counterfactual replay of a logged flight (``quadlog whatif``).

:mod:`quadlog.whatif.reconstruct` (pure numpy/scipy) reconstructs the initial state, the
target's trajectory, the disturbances d_f and d_tau, the applied wrench and the flight
estimator's error from a log's streams; :mod:`quadlog.whatif.load` reads those streams with
bagio. Interface: docs/INTERFACES.md "What-if".

The re-flight and its outputs: :mod:`quadlog.whatif.reflight` (the plant flown by a controller
from a config on the reconstruction), :mod:`quadlog.whatif.figures` (one run's figures),
:mod:`quadlog.whatif.api` (:func:`whatif`, the library entry behind ``quadlog whatif``) and
:mod:`quadlog.whatif.outputs` (whatif.json, traces, overlay, report). Imported lazily: importing
the package does not import the re-flight.
"""

from typing import Any


def __getattr__(name: str) -> Any:
    if name in ("whatif", "WhatifResult", "RunResult", "Candidate"):
        from quadlog.whatif import api

        return getattr(api, name)
    raise AttributeError(name)
