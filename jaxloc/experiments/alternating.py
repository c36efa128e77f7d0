"""The alternating sequence (protocol §2): blocks of zeros and ones, one input unit.

A 1-step network can only learn "same as now" and so errs at every block edge; a
network that must predict 9 steps ahead has to count its way through a block, which
the multi-step loss rewards. Every trial sees the same sequence; trials differ in
their initial weights.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp

from jaxloc.algorithms import metrics
from jaxloc.experiments import common
from jaxloc.models import elman
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Plan

METRICS = ("error", "accuracy_1step", "train_loss")
EXTRA_FILES: tuple[str, ...] = ()
finish = None  # writes nothing besides the common result files


@dataclasses.dataclass(frozen=True)
class GridSection:
    horizons: tuple[int, ...] = (1, 9)
    hidden: tuple[int, ...] = (4,)


@dataclasses.dataclass(frozen=True)
class SequenceSection:
    block: int = 10
    length: int = 200


@dataclasses.dataclass(frozen=True)
class Config:
    sweep: common.SweepSection = common.SweepSection(chunk_passes=2000)
    grid: GridSection = GridSection()
    training: common.TrainingSection = common.TrainingSection()
    sequence: SequenceSection = SequenceSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    hidden: int
    horizon: int
    root_seed: int
    eval_every: int


def validate(cfg: Config) -> None:
    common.check_sweep(cfg.sweep)
    common.check_training(cfg.training)
    common.require_plain_training(cfg.training, "alternating")
    g, s = cfg.grid, cfg.sequence
    for name in ("horizons", "hidden"):
        common.check_sizes(f"grid.{name}", getattr(g, name))
    require(s.block > 0, f"sequence.block must be > 0, got {s.block}")
    require(s.length > 1, f"sequence.length must be > 1, got {s.length}")
    require(
        max(g.horizons) < s.length,
        f"grid.horizons: a horizon of {max(g.horizons)} is longer than the sequence "
        f"({s.length} steps)",
    )


def sequence(block: int, length: int) -> jax.Array:
    """`[length, 1]`: `block` zeros, `block` ones, repeated."""
    return ((jnp.arange(length) // block) % 2).astype(jnp.float32)[:, None]


def configurations(cfg: Config) -> list[dict]:
    return [
        {"horizon": n, "hidden": h}
        for n, h in itertools.product(cfg.grid.horizons, cfg.grid.hidden)
    ]


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    confs = configurations(cfg)
    groups = common.seed_groups(
        confs,
        cfg.sweep,
        cfg.training,
        lambda c: GroupSpec(
            hidden=c["hidden"],
            horizon=c["horizon"],
            root_seed=cfg.sweep.root_seed,
            eval_every=cfg.sweep.eval_every,
        ),
    )
    data = {"x": sequence(cfg.sequence.block, cfg.sequence.length)}
    return Plan(
        groups=groups,
        data=data,
        metric_names=METRICS,
        passes=cfg.sweep.passes,
        eval_every=cfg.sweep.eval_every,
        chunk_passes=cfg.sweep.chunk_passes,
        configurations=tuple(confs),
    )


def init(spec: GroupSpec, row, data):
    return common.init_network(spec.root_seed, row, 1, spec.hidden, spec.horizon)


def block(spec: GroupSpec, state, row, data, eval_index):
    """Train `eval_every` passes over the sequence, then measure error and accuracy."""
    x = data["x"]
    length = x.shape[0]

    params, velocity, losses = elman.train_passes(
        state["params"],
        state["velocity"],
        x[None],
        jnp.array([length]),
        spec.eval_every,
        lr=row["lr"],
        momentum=row["momentum"],
    )
    preds, _ = elman.predict_log(params, x, length)
    error = metrics.masked_mean(metrics.offline_prediction_error(preds, x, length), length)
    correct = (preds[:-1, 0, 0] > 0.5) == (x[1:, 0] > 0.5)
    values = jnp.stack([error, correct.mean(), losses.mean()])
    new_state = {
        "params": params,
        "velocity": velocity,
        "passes": state["passes"] + spec.eval_every,
    }
    return new_state, values
