"""What an experiment hands the program runner: its plan, in groups of experiments that
share array shapes, each with one batch row per experiment."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np


@dataclasses.dataclass(frozen=True)
class Group:
    """Experiments that share array shapes. `static` fixes the shapes (hashable);
    `rows` holds one entry per experiment: named int32/float32 columns of equal length,
    or pytrees of them (a network's weights under one name).

    `cost_column` names a column whose value sets the trip count of a loop in `block`
    (the grid world's training-log count). Experiments batched together with `vmap` run
    such a loop to the largest count among them, so `program.auto_strategies` picks
    batches of equal values; rows should then come in runs of equal value."""

    name: str
    static: Any
    rows: dict[str, Any]
    cost_column: str | None = None

    @property
    def size(self) -> int:
        return len(jax.tree.leaves(self.rows)[0])


@dataclasses.dataclass(frozen=True)
class Plan:
    """Everything the runner needs: the groups, the data every experiment reads
    (replicated on every device), the metric names and the evaluation schedule."""

    groups: tuple[Group, ...]
    data: Any
    metric_names: tuple[str, ...]
    passes: int
    eval_every: int
    chunk_passes: int
    configurations: tuple[dict, ...]  # one dict of labels per configuration id
    unit: str = "pass"  # what `passes` counts (an RL sweep counts episodes)

    @property
    def n_evals(self) -> int:
        return self.passes // self.eval_every


def table(records: list[dict]) -> dict[str, np.ndarray]:
    """Columns from a list of per-experiment dicts of numbers."""
    columns = {}
    for name in records[0]:
        values = np.array([r[name] for r in records])
        columns[name] = values.astype(np.float32 if values.dtype.kind == "f" else np.int32)
    return columns
