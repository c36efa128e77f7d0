"""What an experiment module provides: the `Experiment` protocol.

An experiment is a module (`jaxloc.experiments.grid_world`, ...) that the program runner
(`jaxloc.runtime.program`), the CLI (`jaxloc.sweep`) and the ablations (`jaxloc.ablation`) use
through these members only. Modules satisfy a protocol structurally (PEP 544), so a type
checker checks each module of `EXPERIMENTS` against it, and `isinstance(module,
Experiment)` checks at run time that every member is there.

One member is optional: `outcomes(folder) -> (configuration, {name: values [seeds]})`,
what `finish` measured of one configuration's experiments, seed by seed, which the
ablation summary compares beside the metrics (the sonar sweeps' control and greedy
drives).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from jaxloc.runtime.plan import Plan


@runtime_checkable
class Experiment(Protocol):
    Config: type
    """Frozen dataclass of the sweep file's tables (`jaxloc.runtime.config.load` reads it)."""

    METRICS: tuple[str, ...]
    """Names of the metrics `block` reports at every evaluation."""

    EXTRA_FILES: tuple[str, ...]
    """Files that `finish` writes in the results folder besides the common ones."""

    finish: Callable[[Any, Plan, Any, Path], None] | None
    """`finish(cfg, plan, states, out)`, run once on the final states on the host; None
    when the experiment writes nothing more."""

    configurations: Callable[[Any], list[dict]] | None
    """The configurations of a sweep as label dicts (what ablation variants must share);
    None for a sweep over another run's networks, which shares that run instead."""

    def validate(self, cfg: Any) -> None:
        """Raise `ConfigError` naming the first bad value; reads nothing from disk."""

    def make_plan(self, cfg: Any) -> Plan:
        """The shape groups, their batch rows and data."""

    def init(self, spec: Any, row: Any, data: Any) -> Any:
        """One experiment's initial state, from its group's spec and its batch row."""

    def block(self, spec: Any, state: Any, row: Any, data: Any, eval_index: Any) -> Any:
        """One evaluation period: `(state, metrics)` after the next block of passes."""
