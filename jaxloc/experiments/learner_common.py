"""What the sweeps of modern learners on a finished run's networks share (beyond the
thesis): every chosen network of the run gets one agent, which learns to follow the
route the network was taught (reward: the network's thresholded online error) and is
evaluated greedily every `schedule.eval_every` updates.

A learner module (`jaxloc.learners.ppo`, `.dqn`) enters as a `LearnerKind` (`PPO`,
`DQN`), a world as a `World`: its task environment, an agent's task and the greedy
evaluation. `GRID` is the grid world's (`GridFollow` in the seed's own world,
`schedule.attempts` attempts from the path's first cell, like the Q-learning sweep); the
sonar robot's is in `sonar_learner_common`. All agents are one compiled program. Keys
come from `fold_in(fold_in(root, config_id), seed)`: then 0 for the learner's start, 1
and the update number for each update, 2 and the evaluation number for each evaluation.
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
from jaxloc.learners import dqn, evaluate, ppo
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Plan
from jaxloc.tasks.anticipation import REWARD_ERRORS
from jaxloc.tasks.follow import GridFollow

# After a world's greedy evaluation: training (over the episodes that ended in the
# evaluation period), then the environment steps each agent has taken so far.
TRAIN_METRICS = ("train_return", "train_completion", "train_distance", "env_steps")
# The grid world's greedy evaluation: means over the attempts.
GRID_GREEDY = ("distance", "completion", "steps")
METRICS = GRID_GREEDY + TRAIN_METRICS
EXTRA_FILES: tuple[str, ...] = ()
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class ScheduleSection:
    eval_every: int = 25  # updates per reported point (one greedy evaluation)
    chunk_updates: int = 100  # one checkpoint per chunk
    attempts: int = 100  # greedy attempts per evaluation, as in the Q-learning sweep
    max_steps: int = 180  # an episode's step limit, in training and evaluation
    greedy_ends_on_error: bool = False  # the thesis: the error limit ends no greedy attempt
    root_seed: int = 0


@dataclasses.dataclass(frozen=True)
class TaskSection:
    """What an agent observes and the error its reward thresholds (`FollowTask`)."""

    observe_hidden: bool = True  # ablation: false leaves the network's hidden layer out
    reward_error: str = "online"  # protocol §3; ablation: "offline" (tasks.anticipation)
    observe_sensed: bool = True  # ablation: false leaves r_t out
    observe_prediction: bool = False  # ablation: true adds the network's predicted command

    def options(self) -> dict:
        """The `FollowTask` options."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class LearnerKind:
    """A learner module seen by the sweep: `make(config, env) -> Learner` (its `init`
    and `update`), `policy(runner) -> (obs -> action)`, the greedy policy of a runner,
    and `steps(config)`, the environment steps of one update."""

    make: Callable
    policy: Callable
    steps: Callable[[Any], int]


PPO = LearnerKind(
    make=ppo.make_learner,
    policy=lambda runner: ppo.greedy_policy(runner.params),
    steps=lambda c: c.num_envs * c.num_steps,
)
# A DQN update is one iteration: a step of every environment and one gradient step.
DQN = LearnerKind(
    make=dqn.make_learner,
    policy=lambda runner: dqn.greedy_policy(runner.q),
    steps=lambda c: c.num_envs,
)


@dataclasses.dataclass(frozen=True)
class World:
    """A learner sweep's world. `env(task) -> Environment` for a `TaskSection`;
    `task_params(spec, row, data)`, an agent's task; `evaluate(key, policy, env,
    env_params, spec, data)`, the greedy evaluation's means, named by `greedy`."""

    env: Callable
    task_params: Callable
    evaluate: Callable
    greedy: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    hidden: int
    horizon: int
    learner: Any  # the learner's frozen config (PPOConfig, DQNConfig)
    schedule: ScheduleSection
    task: TaskSection
    world: Any  # what the world's functions need of it (the grid's `GridWorldParams`)


def validate(cfg, updates: int) -> None:
    """`cfg` has `schedule`, `reward` and `task` sections; `updates` in all. The source
    is the world's to check."""
    s, r = cfg.schedule, cfg.reward
    for name in ("eval_every", "chunk_updates", "attempts", "max_steps"):
        if hasattr(s, name):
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
    require(
        cfg.task.reward_error in REWARD_ERRORS,
        f"task.reward_error must be one of {', '.join(REWARD_ERRORS)}, "
        f"got {cfg.task.reward_error!r}",
    )


def validate_grid(cfg, updates: int) -> None:
    validate(cfg, updates)
    check_grid_source(cfg.source)


def make_grid_plan(cfg, learner_config, updates: int, unit: str, demonstrations=False) -> Plan:
    """The plan of one agent per chosen network; with `demonstrations` its data holds
    the networks' training logs too (`GridSource.train_logs`)."""
    validate_grid(cfg, updates)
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
        data={
            "world": source.worlds,
            "reward": cfg.reward,
            **(source.train_logs if demonstrations else {}),
        },
        metric_names=METRICS,
        passes=updates,
        eval_every=s.eval_every,
        chunk_passes=s.chunk_updates,
        configurations=source.configurations,
        unit=unit,
    )


def grid_task_params(spec: GroupSpec, row, data):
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
        progress=spec.world.progress,
    )


def grid_evaluate(key, policy, env, params, spec: GroupSpec, data) -> dict:
    """`schedule.attempts` greedy attempts from the path's first cell: the means of
    `GRID_GREEDY`."""
    s = spec.schedule
    greedy = evaluate.greedy_attempts(
        key, policy, env, params, s.attempts, s.max_steps, s.greedy_ends_on_error
    )
    return {
        "distance": greedy["distance"].mean(dtype=jnp.float32),
        "completion": greedy["completed"].mean(dtype=jnp.float32),
        "steps": greedy["steps"].mean(dtype=jnp.float32),
    }


GRID = World(
    env=lambda task: GridFollow(**task.options()),
    task_params=grid_task_params,
    evaluate=grid_evaluate,
    greedy=GRID_GREEDY,
)


def agent_key(spec: GroupSpec, row, stream: int):
    """The agent's key of `stream` (0 its start, 1 its updates, 2 its evaluations)."""
    key = common.experiment_key(spec.schedule.root_seed, row["config_id"], row["seed"])
    return jax.random.fold_in(key, stream)


def init(kind: LearnerKind, world: World, spec: GroupSpec, row, data):
    learner = kind.make(spec.learner, world.env(spec.task))
    return learner.init(agent_key(spec, row, 0), world.task_params(spec, row, data))


def block(kind: LearnerKind, world: World, spec: GroupSpec, state, row, data, eval_index):
    """`schedule.eval_every` updates, then a greedy evaluation: `(state, metrics)`, the
    world's greedy means, then `TRAIN_METRICS`."""
    s, env = spec.schedule, world.env(spec.task)
    learner = kind.make(spec.learner, env)
    params = world.task_params(spec, row, data)
    update_key = agent_key(spec, row, 1)

    def one_update(runner, i):
        key = jax.random.fold_in(update_key, eval_index * s.eval_every + i)
        return learner.update(runner, key, params)

    state, trained = jax.lax.scan(one_update, state, jnp.arange(s.eval_every))
    trained = jax.tree.map(jnp.sum, trained)
    episodes = jnp.maximum(trained["episodes"], 1.0)
    key = jax.random.fold_in(agent_key(spec, row, 2), eval_index)
    greedy = world.evaluate(key, kind.policy(state), env, params, spec, data)
    steps = (eval_index + 1) * s.eval_every * kind.steps(spec.learner)
    values = jnp.stack(
        [
            *(greedy[name] for name in world.greedy),
            trained["return"] / episodes,
            trained["completed"] / episodes,
            trained["distance"] / episodes,
            jnp.asarray(steps, jnp.float32),
        ]
    )
    return state, values
