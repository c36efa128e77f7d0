"""Bootstrapping from one demonstration (beyond the thesis, protocol §3 "Bootstrapping"):
a network trained on one teacher log drives the robot by predictive control, and the
drives that complete the path are added to its training set, round by round.

One experiment is one (horizon, hidden, seed) and holds four networks, the arms, that
start from the same weights and train on the same seed's world and teacher logs as the
grid-world sweep (the same key stream; `grid_world.make_data`):

* `bootstrap`: starts on `first_logs` teacher logs; after every round (`eval_every`
  passes) the evaluation's predictive-control attempts that completed the path are added,
  at most `max_added` a round, up to `max_logs` logs in all;
* `passes_only`: the same passes, nothing added (does more training alone do it?);
* `teacher_logs`: adds as many new teacher logs as `bootstrap` added that round (how
  close does self-training get to more demonstrations?);
* `teacher_start`: trained on `compare_logs` teacher logs from the start (the grid-world
  sweep's many-log networks).

Each round trains every arm, scores each on the same `control_attempts` attempts (the
same keys: a paired comparison) and then adds. An attempt is kept only if it completed
(it never left the one-cell band and reached the last cell, protocol §3): the rule the
evaluation scores by. The network key is the grid-world sweep's for `train_logs = [1]`,
so with `accept = false` every arm but `teacher_start` is, bit for bit, that sweep's
one-log run.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.envs import grid_world as gw
from jaxloc.experiments import common
from jaxloc.experiments import grid_world as base
from jaxloc.models import elman
from jaxloc.runtime import results
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Group, Plan, table
from jaxloc.tasks import grid_path

ARMS = ("bootstrap", "passes_only", "teacher_logs", "teacher_start")
ARM_METRICS = ("completion", "distance", "test", "logs", "train_loss")
METRICS = (*(f"{m}_{arm}" for arm in ARMS for m in ARM_METRICS), "added")
EXTRA_FILES = ("added_drives.npz",)


@dataclasses.dataclass(frozen=True)
class GridSection:
    horizons: tuple[int, ...] = (10,)
    hidden: tuple[int, ...] = (80,)


@dataclasses.dataclass(frozen=True)
class BootstrapSection:
    first_logs: int = 1  # the demonstrations the loop starts from
    compare_logs: int = 10  # `teacher_start`'s teacher logs
    max_added: int = 10  # [ours] drives added a round, at most
    max_logs: int = 100  # [ours] the training set's bound, demonstrations included
    accept: bool = True  # false: nothing is added, every arm is plain training


@dataclasses.dataclass(frozen=True)
class Config:
    sweep: common.SweepSection = common.SweepSection(eval_every=500, chunk_passes=500)
    grid: GridSection = GridSection()
    training: common.TrainingSection = common.TrainingSection()
    world: base.WorldSection = base.WorldSection()
    eval: base.EvalSection = base.EvalSection()
    bootstrap: BootstrapSection = BootstrapSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    """Static description of one shape group (hashable: it keys the compiled program)."""

    hidden: int
    horizon: int
    world: gw.GridWorldParams
    eval: base.EvalSection
    bootstrap: BootstrapSection
    root_seed: int
    eval_every: int


def configurations(cfg: Config) -> list[dict]:
    """(horizon, hidden) in a fixed order: the configuration id is the grid-world sweep's
    for `train_logs = [1]`, so the networks start from that sweep's weights."""
    return [
        {"horizon": n, "hidden": h}
        for n, h in itertools.product(cfg.grid.horizons, cfg.grid.hidden)
    ]


def as_grid_world(cfg: Config) -> base.Config:
    """The grid-world sweep whose data (worlds, teacher logs) this one reads: its training
    pool holds `max_logs` logs per seed."""
    grid = base.GridSection(
        horizons=cfg.grid.horizons, hidden=cfg.grid.hidden, train_logs=(cfg.bootstrap.max_logs,)
    )
    return base.Config(
        sweep=cfg.sweep, grid=grid, training=cfg.training, world=cfg.world, eval=cfg.eval
    )


def validate(cfg: Config) -> None:
    base.validate(as_grid_world(cfg))
    common.require_plain_training(cfg.training, "grid_world_bootstrap")
    b, w = cfg.bootstrap, cfg.world
    for name in ("first_logs", "compare_logs", "max_added", "max_logs"):
        require(getattr(b, name) > 0, f"bootstrap.{name} must be > 0, got {getattr(b, name)}")
    for name in ("first_logs", "compare_logs"):
        require(
            getattr(b, name) <= b.max_logs,
            f"bootstrap.{name} ({getattr(b, name)}) exceeds bootstrap.max_logs ({b.max_logs})",
        )
    require(
        w.command_chosen == "before_sensing",
        "world.command_chosen must be before_sensing in grid_world_bootstrap: a drive's "
        "log carries the command executed from each step, as a teacher log does",
    )
    require(
        cfg.eval.control_max_steps < w.max_log_len,
        f"eval.control_max_steps ({cfg.eval.control_max_steps}) must be below "
        f"world.max_log_len ({w.max_log_len}): a completed drive is kept as a log",
    )


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    data = base.trim_logs(base.make_data(as_grid_world(cfg)))
    # One row length for teacher logs and drives: a drive logs at most max_steps + 1 rows.
    rows = max(data["train_x"].shape[2], cfg.eval.control_max_steps + 1)
    data["train_x"] = jnp.pad(
        data["train_x"], ((0, 0), (0, 0), (0, rows - data["train_x"].shape[2]), (0, 0))
    )
    groups = []
    for cid, c in enumerate(configurations(cfg)):
        spec = GroupSpec(
            hidden=c["hidden"],
            horizon=c["horizon"],
            world=base.world_params(cfg.world),
            eval=cfg.eval,
            bootstrap=cfg.bootstrap,
            root_seed=cfg.sweep.root_seed,
            eval_every=cfg.sweep.eval_every,
        )
        records = [
            {"config_id": cid, "seed": s, "lr": cfg.training.lr, "momentum": cfg.training.momentum}
            for s in range(cfg.sweep.seeds)
        ]
        groups.append(
            Group(name=f"n{c['horizon']}_h{c['hidden']}", static=spec, rows=table(records))
        )
    return Plan(
        groups=tuple(groups),
        data=data,
        metric_names=METRICS,
        passes=cfg.sweep.passes,
        eval_every=cfg.sweep.eval_every,
        chunk_passes=cfg.sweep.chunk_passes,
        configurations=tuple(configurations(cfg)),
    )


def init(spec: GroupSpec, row, data):
    """Four copies of the grid-world sweep's initial network, the bootstrap arm's own
    training set (its first logs the teacher's; `round` -1 for them) and the cells of
    every logged drive, for the figure of what was added."""
    one = common.init_network(spec.root_seed, row, gw.N_IN, spec.hidden, spec.horizon)
    b = spec.bootstrap
    seed_data = base.seed_data_of(row, data)
    pool_x, pool_len = seed_data["train_x"], seed_data["train_len"]
    first = jnp.arange(b.max_logs) < b.first_logs
    rows = pool_x.shape[1]
    return {
        "params": jax.tree.map(lambda a: jnp.stack([a] * len(ARMS)), one["params"]),
        "velocity": jax.tree.map(lambda a: jnp.stack([a] * len(ARMS)), one["velocity"]),
        "passes": one["passes"],
        "logs": jnp.array([b.first_logs, b.first_logs, b.first_logs, b.compare_logs], jnp.int32),
        "own_x": jnp.where(first[:, None, None], pool_x, 0.0),
        "own_len": jnp.where(first, pool_len, 0),
        "own_cells": jnp.full((b.max_logs, rows, 2), -1, jnp.int32),
        "own_round": jnp.where(first, -1, -2).astype(jnp.int32),  # -2: an empty slot
    }


def accepted_slots(completed, count, max_added: int, max_logs: int):
    """Where each attempt goes in a training set of `count` logs: the completed attempts
    in attempt order, at most `max_added` and up to `max_logs` logs in all, take the next
    slots; the others get `max_logs` (out of range, dropped). Returns `(slots, added)`."""
    order = jnp.argsort(~completed, stable=True)  # the completed attempts first, in order
    rank = jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0]))
    added = jnp.minimum(jnp.minimum(completed.sum(), max_added), max_logs - count)
    slots = jnp.where(completed & (rank < added), count + rank, max_logs)
    return slots.astype(jnp.int32), added.astype(jnp.int32)


def grow(state, completed, x, length, cells, eval_index, b: BootstrapSection):
    """The end of a round: the bootstrap arm's completed drives (of `[attempts, ...]`
    `x`, `length`, `cells`) go into its own training set, as `accepted_slots` places
    them, and `teacher_logs` takes as many more of the teacher's. Returns `(state,
    added)`; with `b.accept` false nothing is added."""
    count = state["logs"][0]
    slots, added = accepted_slots(completed, count, b.max_added, b.max_logs)
    if not b.accept:
        slots, added = jnp.full_like(slots, b.max_logs), jnp.int32(0)
    rows = state["own_x"].shape[1]

    def padded(a, fill=0):
        return jnp.pad(a, ((0, 0), (0, rows - a.shape[1]), (0, 0)), constant_values=fill)

    grown = jnp.array([1, 0, 1, 0], jnp.int32) * added
    return {
        **state,
        "logs": jnp.minimum(state["logs"] + grown, b.max_logs),
        "own_x": state["own_x"].at[slots].set(padded(x), mode="drop"),
        "own_len": state["own_len"].at[slots].set(length, mode="drop"),
        "own_cells": state["own_cells"].at[slots].set(padded(cells, -1), mode="drop"),
        "own_round": state["own_round"].at[slots].set(eval_index, mode="drop"),
    }, added


def train_arms(spec: GroupSpec, state, row, pool_x, pool_len):
    """`eval_every` passes for every arm, each on its own training set."""
    logs_x = jnp.stack([state["own_x"], *[pool_x] * (len(ARMS) - 1)])
    logs_len = jnp.stack([state["own_len"], *[pool_len] * (len(ARMS) - 1)])

    def one(params, velocity, x, length, n_logs):
        return elman.train_passes(
            params,
            velocity,
            x,
            length,
            spec.eval_every,
            first_pass=state["passes"],
            n_logs=n_logs,
            lr=row["lr"],
            momentum=row["momentum"],
            steps=jnp.max(logs_len) - 1,
        )

    return jax.vmap(one)(state["params"], state["velocity"], logs_x, logs_len, state["logs"])


def drives(spec: GroupSpec, params, row, seed_data, eval_index):
    """Every arm's `control_attempts` recorded attempts on the same keys (those of the
    grid-world sweep's evaluation): distance, completed, log, length and cells,
    each `[arms, attempts, ...]`."""
    key = common.experiment_key(spec.root_seed, row["config_id"], row["seed"])
    keys = jax.random.split(jax.random.fold_in(key, 1 + eval_index), spec.eval.control_attempts)
    path = gw.make_paths(spec.world)["original"]

    def attempt(net, k):
        return grid_path.control_attempt(
            k,
            net,
            seed_data["world"],
            path,
            spec.world,
            spec.eval.control_lookahead,
            spec.eval.control_max_steps,
            record=True,
        )

    return jax.vmap(lambda net: jax.vmap(lambda k: attempt(net, k))(keys))(params)


def block(spec: GroupSpec, state, row, data, eval_index):
    """One round: train, score every arm, then add the bootstrap arm's completed drives
    (and as many teacher logs to `teacher_logs`). Returns `(state, metrics)`."""
    seed_data = base.seed_data_of(row, data)
    pool_x, pool_len = seed_data["train_x"], seed_data["train_len"]
    params, velocity, losses = train_arms(spec, state, row, pool_x, pool_len)
    distance, completed, x, length, cells = drives(spec, params, row, seed_data, eval_index)
    test = jax.vmap(
        lambda p: base.mean_offline_error(p, seed_data["test_x"], seed_data["test_len"])
    )(params)
    trained = {**state, "params": params, "velocity": velocity}
    trained["passes"] = state["passes"] + spec.eval_every
    new, added = grow(trained, completed[0], x[0], length[0], cells[0], eval_index, spec.bootstrap)
    per_arm = jnp.stack(
        [
            completed.mean(axis=1),
            distance.mean(axis=1),
            test,
            state["logs"].astype(jnp.float32),
            losses.mean(axis=1),
        ],
        axis=1,
    )  # [arms, ARM_METRICS]
    values = jnp.concatenate([per_arm.reshape(-1), added.astype(jnp.float32)[None]])
    return new, values.astype(jnp.float32)


def finish(cfg: Config, plan: Plan, states, out: Path) -> None:
    """`added_drives.npz`: per group and seed, the bootstrap arm's training set at the
    end, the cells of each drive it added and the round it was added in."""
    arrays = {}
    for group, state in zip(plan.groups, states):
        for name in ("own_cells", "own_len", "own_round"):
            arrays[f"{group.name}_{name.removeprefix('own_')}"] = np.asarray(state[name])
    arrays["original_path"] = np.asarray(gw.make_paths(base.world_params(cfg.world))["original"])
    results.atomic_write_npz(out / "added_drives.npz", **arrays)
