"""What the sweeps of modern learners on a grid-world run's networks share (beyond the
thesis): every 10-step network of the run gets one agent, which learns the
`jaxloc.tasks.follow.GridFollow` task in its own seed's world (reward: the network's
thresholded online error) and is evaluated greedily, like the Q-learning sweep, by
`schedule.attempts` attempts from the path's first cell every `schedule.eval_every`
updates.

A learner module (`jaxloc.learners.ppo`, `.dqn`) enters as a `LearnerKind`; all agents
are one compiled program. Keys come from `fold_in(fold_in(root, config_id), seed)`: then
0 for the learner's start, 1 and the update number for each update, 2 and the evaluation
number for each evaluation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from jaxloc.envs import grid_world as gw
from jaxloc.experiments import common
from jaxloc.experiments.rl_common import check_grid_source, grid_source
from jaxloc.learners import evaluate
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Plan
from jaxloc.tasks.follow import GridFollow

# Greedy evaluation (over the attempts), then training (over the episodes that ended
# in the evaluation period), then the environment steps each agent has taken so far.
METRICS = (
    "distance",
    "completion",
    "steps",
    "train_return",
    "train_completion",
    "train_distance",
    "env_steps",
)
EXTRA_FILES: tuple[str, ...] = ()
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class ScheduleSection:
    eval_every: int = 25  # updates per reported point (one greedy evaluation)
    chunk_updates: int = 100  # one checkpoint per chunk
    attempts: int = 100  # greedy attempts per evaluation, as in the Q-learning sweep
    max_steps: int = 180  # an episode's step limit, in training and evaluation
    root_seed: int = 0


@dataclasses.dataclass(frozen=True)
class TaskSection:
    observe_hidden: bool = True  # ablation: false leaves the network's hidden layer out


@dataclasses.dataclass(frozen=True)
class LearnerKind:
    """A learner module seen by the sweep: `make(config, env) -> Learner` (its `init`
    and `update`), `policy(runner) -> (obs -> action)`, the greedy policy of a runner,
    and `steps(config)`, the environment steps of one update."""

    make: Callable
    policy: Callable
    steps: Callable[[Any], int]


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    hidden: int
    horizon: int
    learner: Any  # the learner's frozen config (PPOConfig, DQNConfig)
    schedule: ScheduleSection
    task: TaskSection
    world: gw.GridWorldParams


def validate(cfg, updates: int) -> None:
    """`cfg` has `source`, `schedule`, `reward` and `task` sections; `updates` in all."""
    s, r = cfg.schedule, cfg.reward
    for name in ("eval_every", "chunk_updates", "attempts", "max_steps"):
        require(getattr(s, name) > 0, f"schedule.{name} must be > 0, got {getattr(s, name)}")
    require(s.root_seed >= 0, f"schedule.root_seed must be >= 0, got {s.root_seed}")
    require(
        s.chunk_updates % s.eval_every == 0,
        f"schedule.chunk_updates ({s.chunk_updates}) "
        f"must be a multiple of schedule.eval_every ({s.eval_every})",
    )
    require(
        updates % s.chunk_updates == 0,
        f"the updates ({updates}) must be a multiple of schedule.chunk_updates ({s.chunk_updates})",
    )
    require(
        r.good_below <= r.end_above,
        f"reward.good_below ({r.good_below}) exceeds reward.end_above ({r.end_above})",
    )
    check_grid_source(cfg.source)


def make_plan(cfg, learner_config, updates: int, unit: str) -> Plan:
    validate(cfg, updates)
    source = grid_source(
        cfg.source,
        lambda net, world: GroupSpec(
            hidden=net["hidden"],
            horizon=net["horizon"],
            learner=learner_config,
            schedule=cfg.schedule,
            task=cfg.task,
            world=world,
        ),
    )
    s = cfg.schedule
    return Plan(
        groups=source.groups,
        data={"world": source.worlds, "reward": cfg.reward},
        metric_names=METRICS,
        passes=updates,
        eval_every=s.eval_every,
        chunk_passes=s.chunk_updates,
        configurations=source.configurations,
        unit=unit,
    )


def task_params(spec: GroupSpec, row, data):
    """The agent's task: its seed's world, its network, the original path."""
    path = gw.make_paths(spec.world)["original"]
    return GridFollow.params_for(
        data["world"][row["seed"]],
        row["net"],
        path,
        thresholds=data["reward"],
        move_prob=spec.world.move_prob,
        sensor_noise=spec.world.sensor_noise,
        max_steps_in_episode=spec.schedule.max_steps,
    )


def _key(spec: GroupSpec, row, stream: int):
    key = common.experiment_key(spec.schedule.root_seed, row["config_id"], row["seed"])
    return jax.random.fold_in(key, stream)


def init(kind: LearnerKind, spec: GroupSpec, row, data):
    learner = kind.make(spec.learner, GridFollow(spec.task.observe_hidden))
    return learner.init(_key(spec, row, 0), task_params(spec, row, data))


def block(kind: LearnerKind, spec: GroupSpec, state, row, data, eval_index):
    """`schedule.eval_every` updates, then a greedy evaluation: `(state, METRICS)`."""
    s, env = spec.schedule, GridFollow(spec.task.observe_hidden)
    learner = kind.make(spec.learner, env)
    params = task_params(spec, row, data)
    update_key = _key(spec, row, 1)

    def one_update(runner, i):
        key = jax.random.fold_in(update_key, eval_index * s.eval_every + i)
        return learner.update(runner, key, params)

    state, trained = jax.lax.scan(one_update, state, jnp.arange(s.eval_every))
    trained = jax.tree.map(jnp.sum, trained)
    episodes = jnp.maximum(trained["episodes"], 1.0)
    key = jax.random.fold_in(_key(spec, row, 2), eval_index)
    greedy = evaluate.greedy_attempts(key, kind.policy(state), env, params, s.attempts, s.max_steps)
    steps = (eval_index + 1) * s.eval_every * kind.steps(spec.learner)
    values = jnp.stack(
        [
            greedy["distance"].mean(dtype=jnp.float32),
            greedy["completed"].mean(dtype=jnp.float32),
            greedy["steps"].mean(dtype=jnp.float32),
            trained["return"] / episodes,
            trained["completed"] / episodes,
            trained["distance"] / episodes,
            jnp.asarray(steps, jnp.float32),
        ]
    )
    return state, values
