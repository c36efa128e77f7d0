"""What every experiment shares: the sweep and training sections of its config, their
checks, and the keys derived from (configuration, seed) only."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxloc.models import elman
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Group, table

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
    # The conventions of the thesis' toolkits, for ablation (protocol §4): a constant added
    # to the sigmoid's derivative in backprop, and biases drawn like the weights.
    derivative_offset: float = 0.0
    bias_init: str = "zero"  # or "uniform": U(-0.1, 0.1)


def check_sizes(name: str, values) -> None:
    """A configuration axis: positive, no duplicates."""
    require(all(v > 0 for v in values), f"{name} must all be > 0, got {list(values)}")
    require(len(set(values)) == len(values), f"{name} has duplicates: {list(values)}")


def check_training(t: TrainingSection) -> None:
    require(t.lr > 0, f"training.lr must be > 0, got {t.lr}")
    require(0 <= t.momentum < 1, f"training.momentum must be in [0, 1), got {t.momentum}")
    require(
        t.derivative_offset >= 0,
        f"training.derivative_offset must be >= 0, got {t.derivative_offset}",
    )
    require(
        t.bias_init in elman.BIAS_INITS,
        f"training.bias_init must be one of {', '.join(elman.BIAS_INITS)}, got {t.bias_init!r}",
    )


def require_plain_training(t: TrainingSection, sweep_name: str) -> None:
    """Refuse the ablation options of `TrainingSection` in a sweep that does not run them."""
    plain = TrainingSection(lr=t.lr, momentum=t.momentum)
    for name in ("derivative_offset", "bias_init"):
        require(
            getattr(t, name) == getattr(plain, name),
            f"training.{name} is not supported by the {sweep_name} sweep (only by grid_world)",
        )


def init_network(
    root_seed: int, row, n_in: int, n_hidden: int, horizon: int, bias_init: str = "zero"
):
    """Training state of one experiment: its Elman network, zero velocity, pass counter."""
    key = experiment_key(root_seed, row["config_id"], row["seed"])
    params = elman.init_params(jax.random.fold_in(key, 0), n_in, n_hidden, horizon, bias_init)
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


def seed_groups(
    configurations: list[dict], sweep: SweepSection, training: TrainingSection, make_spec
) -> tuple[Group, ...]:
    """One group per `{"horizon", "hidden"}` configuration, its seeds as the rows;
    `make_spec(configuration)` gives the group's static spec."""
    groups = []
    for cid, c in enumerate(configurations):
        records = [
            {"config_id": cid, "seed": seed, "lr": training.lr, "momentum": training.momentum}
            for seed in range(sweep.seeds)
        ]
        groups.append(
            Group(name=f"n{c['horizon']}_h{c['hidden']}", static=make_spec(c), rows=table(records))
        )
    return tuple(groups)


def experiment_key(root_seed: int, config_id, seed) -> jax.Array:
    """`fold_in(fold_in(root, config_id), seed)`: a key per experiment that does not depend
    on which other experiments run (docs/running.md, *How a sweep becomes one program*)."""
    root = jax.random.key(root_seed)
    return jax.random.fold_in(jax.random.fold_in(root, config_id), seed)


def data_key(root_seed: int, seed) -> jax.Array:
    """Key of the data of one seed, shared by all configurations (paired comparison)."""
    return experiment_key(root_seed, DATA_STREAM, seed)
