"""``quadlog tune``: choose the gains that would have flown every recorded flight safely and
best, by re-flying each candidate closed loop on each flight's reconstructed disturbances
(quadlog.whatif) and searching the space with a seeded optimiser.

:mod:`quadlog.tune.space` (SPACE.toml), :mod:`quadlog.tune.constraints` (what every re-flight
must meet), :mod:`quadlog.tune.objective` (the normalised, robust objective and the Pareto
front), :mod:`quadlog.tune.flights` (the logs reconstructed, the baselines' fidelity),
:mod:`quadlog.tune.search` (trials, the resume store, the optimisers),
:mod:`quadlog.tune.api` (:func:`tune`), :mod:`quadlog.tune.outputs` and
:mod:`quadlog.tune.report` (the files). docs/tune.md. Imported lazily.
"""

from typing import Any


def __getattr__(name: str) -> Any:
    if name in ("tune", "TuneResult", "SCHEMA"):
        from quadlog.tune import api

        return getattr(api, name)
    raise AttributeError(name)
