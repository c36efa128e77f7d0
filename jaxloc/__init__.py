"""jaxloc: implicit robot localization through prediction, in JAX.

The layers, each importing only those before it: `envs` (the worlds), `models` (the
networks), `algorithms`, `tasks` and `learners` (what runs networks on worlds, in that
order), `runtime` (what runs a sweep), `experiments` (one module per sweep), `plots`
(figures from saved results), and the commands at the top: `sweep`, `ablation`,
`localization`, `learner_comparison`, `corner_payoff`, `route_errors`.
"""

import importlib

__version__ = "0.1.0"

# `from jaxloc import elman` (and the other modules that lived here) keeps working, and
# imports the module only when asked: importing `jaxloc` alone loads no JAX.
_MOVED = {
    "elman": "jaxloc.models.elman",
    "autoencoder": "jaxloc.models.autoencoder",
    "metrics": "jaxloc.algorithms.metrics",
    "control": "jaxloc.algorithms.control",
    "rl": "jaxloc.algorithms.rl",
    "recognition": "jaxloc.algorithms.recognition",
    "config": "jaxloc.runtime.config",
    "results": "jaxloc.runtime.results",
}


def __getattr__(name: str):
    if name in _MOVED:
        return importlib.import_module(_MOVED[name])
    raise AttributeError(f"module 'jaxloc' has no attribute {name!r}")
