"""What every experiment shares: the sweep section of its config, the plan it hands to
the program runner, and the keys derived from (configuration, seed) only."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc import config as config_lib
from jaxloc import elman
from jaxloc.checkpoints import Checkpoints, NoCheckpointError
from jaxloc.config import ConfigError, require

# Pseudo configuration id for data drawn per seed and shared by every configuration.
DATA_STREAM = 2**32 - 1


@dataclasses.dataclass(frozen=True)
class SweepSection:
    seeds: int = 30
    passes: int = 20_000
    eval_every: int = 100
    chunk_passes: int = 500
    root_seed: int = 0


@dataclasses.dataclass(frozen=True)
class TrainingSection:
    lr: float = 0.001
    momentum: float = 0.5


def check_sizes(name: str, values) -> None:
    """A configuration axis: positive, no duplicates."""
    require(all(v > 0 for v in values), f"{name} must all be > 0, got {list(values)}")
    require(len(set(values)) == len(values), f"{name} has duplicates: {list(values)}")


def check_training(t: TrainingSection) -> None:
    require(t.lr > 0, f"training.lr must be > 0, got {t.lr}")
    require(0 <= t.momentum < 1, f"training.momentum must be in [0, 1), got {t.momentum}")


def init_network(root_seed: int, row, n_in: int, n_hidden: int, horizon: int):
    """Training state of one experiment: its Elman network, zero velocity, pass counter."""
    key = experiment_key(root_seed, row["config_id"], row["seed"])
    params = elman.init_params(jax.random.fold_in(key, 0), n_in, n_hidden, horizon)
    return {"params": params, "velocity": elman.zeros_like(params), "passes": jnp.int32(0)}


def check_sweep(s: SweepSection) -> None:
    for name in ("seeds", "passes", "eval_every", "chunk_passes"):
        require(getattr(s, name) > 0, f"sweep.{name} must be > 0, got {getattr(s, name)}")
    require(s.root_seed >= 0, f"sweep.root_seed must be >= 0, got {s.root_seed}")
    require(
        s.chunk_passes % s.eval_every == 0,
        f"sweep.chunk_passes ({s.chunk_passes}) must be a multiple of sweep.eval_every "
        f"({s.eval_every})",
    )
    require(
        s.passes % s.chunk_passes == 0,
        f"sweep.passes ({s.passes}) must be a multiple of sweep.chunk_passes ({s.chunk_passes})",
    )


@dataclasses.dataclass(frozen=True)
class Group:
    """Experiments that share array shapes. `static` fixes the shapes (hashable);
    `rows` holds one entry per experiment (int32/float32 columns of equal length).

    `cost_column` names a column whose value sets the trip count of a loop in `block`
    (the grid world's training-log count). Experiments batched together with `vmap` run
    such a loop to the largest count among them, so `program.auto_strategies` picks
    batches of equal values; rows should then come in runs of equal value."""

    name: str
    static: Any
    rows: dict[str, np.ndarray]
    cost_column: str | None = None

    @property
    def size(self) -> int:
        return len(next(iter(self.rows.values())))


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


def experiment_key(root_seed: int, config_id, seed) -> jax.Array:
    """`fold_in(fold_in(root, config_id), seed)` (DESIGN.md)."""
    root = jax.random.key(root_seed)
    return jax.random.fold_in(jax.random.fold_in(root, config_id), seed)


def data_key(root_seed: int, seed) -> jax.Array:
    """Key of the data of one seed, shared by all configurations (paired comparison)."""
    return experiment_key(root_seed, DATA_STREAM, seed)


def table(records: list[dict]) -> dict[str, np.ndarray]:
    """Columns from a list of per-experiment dicts of numbers."""
    columns = {}
    for name in records[0]:
        values = np.array([r[name] for r in records])
        columns[name] = values.astype(np.float32 if values.dtype.kind == "f" else np.int32)
    return columns


def finished_run_config(folder: Path, sweep_name: str, cls):
    """The configuration (an instance of `cls`) of the finished `sweep_name` run in
    `folder`; a `ConfigError` naming the command that makes or finishes it otherwise."""
    folder = Path(folder)
    make = f"python -m jaxloc.sweep {sweep_name}" + (" --quick" if folder.name == "quick"
                                                      else f" --out {folder}")
    if not (folder / "config.json").is_file() or not (folder / "checkpoints").is_dir():
        raise ConfigError(f"no {sweep_name} run in {folder} (its config.json and "
                          f"checkpoints/ are missing); make it with: {make}")
    if not (folder / "metrics.npz").is_file():
        raise ConfigError(f"the {sweep_name} run in {folder} is unfinished; finish it with: "
                          f"{make} --resume")
    try:
        return config_lib.from_dict(cls, json.loads((folder / "config.json").read_text()))
    except (ValueError, ConfigError) as err:
        raise ConfigError(f"{folder / 'config.json'} is not a {sweep_name} configuration: "
                          f"{err}") from None


def final_states(folder: Path, sweep: SweepSection) -> list:
    """Per group, the training states (numpy) of a finished run's last checkpoint."""
    store = Checkpoints(Path(folder).resolve() / "checkpoints", create=False)
    try:
        saved = store.restore_latest()
    except NoCheckpointError as err:
        raise ConfigError(str(err)) from None
    finally:
        store.close()
    n_chunks = sweep.passes // sweep.chunk_passes
    if int(saved["next_chunk"]) != n_chunks:
        raise ConfigError(f"the newest checkpoint in {folder} is from chunk "
                          f"{int(saved['next_chunk'])} of {n_chunks}, not the end of the run")
    return saved["states"]
