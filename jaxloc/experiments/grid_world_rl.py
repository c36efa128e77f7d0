"""Q-learning from prediction error in the grid world (protocol §3), on the trained
networks of a finished grid-world sweep (read from its checkpoints).

Every network of the chosen horizons (the 10-step ones: 9 configurations x 30 seeds)
gets its own Q-learning agent, in its own seed's world, from the path's first cell. All
agents are one compiled program; each reported point is an epoch of `epoch` episodes.
Agent keys come from `fold_in(fold_in(root, config_id), seed)` and the episode number.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxloc.algorithms import rl
from jaxloc.envs import grid_world as gw
from jaxloc.experiments import common
from jaxloc.experiments.rl_common import (
    QAgentSection,
    SourceSection,
    agent_params,
    check_grid_source,
    check_q_agent,
    grid_source,
)
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Plan
from jaxloc.tasks import grid_path

METRICS = ("distance", "completion", "moved", "steps")
EXTRA_FILES: tuple[str, ...] = ()
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class ScheduleSection:
    training_episodes: int = 10_000
    greedy_episodes: int = 5_000
    epoch: int = 100  # episodes per reported point
    chunk_episodes: int = 1_000  # one checkpoint per chunk
    max_steps: int = 180
    learn_while_greedy: bool = True  # [ours]: greedy episodes still update Q online
    # Thesis (its sonar evaluation, "episodes are not terminated when the online prediction
    # error exceeds the limit"): greedy episodes go on past the limit; True ends them there.
    greedy_ends_on_error: bool = False
    root_seed: int = 0


@dataclasses.dataclass(frozen=True)
class AgentSection(QAgentSection):
    """Exploration rises from `epsilon_min` to `epsilon_max` along an episode (protocol §3)."""

    epsilon_min: float = 1e-4
    epsilon_max: float = 0.2


@dataclasses.dataclass(frozen=True)
class Config:
    source: SourceSection = SourceSection()
    schedule: ScheduleSection = ScheduleSection()
    agent: AgentSection = AgentSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    hidden: int
    horizon: int
    q_hidden: int
    world: gw.GridWorldParams
    schedule: ScheduleSection


def validate(cfg: Config) -> None:
    s, a = cfg.schedule, cfg.agent
    for name in ("training_episodes", "epoch", "chunk_episodes", "max_steps"):
        require(getattr(s, name) > 0, f"schedule.{name} must be > 0, got {getattr(s, name)}")
    for name in ("greedy_episodes", "root_seed"):
        require(getattr(s, name) >= 0, f"schedule.{name} must be >= 0, got {getattr(s, name)}")
    total = s.training_episodes + s.greedy_episodes
    require(
        s.chunk_episodes % s.epoch == 0,
        f"schedule.chunk_episodes ({s.chunk_episodes}) "
        f"must be a multiple of schedule.epoch ({s.epoch})",
    )
    require(
        total % s.chunk_episodes == 0,
        f"schedule: training + greedy episodes ({total}) "
        f"must be a multiple of schedule.chunk_episodes ({s.chunk_episodes})",
    )
    check_agent(a)
    check_grid_source(cfg.source)


def check_agent(a: AgentSection) -> None:
    check_q_agent(a)
    require(
        0 < a.epsilon_min <= a.epsilon_max <= 1,
        f"agent: need 0 < epsilon_min <= epsilon_max <= 1, got {a.epsilon_min}, {a.epsilon_max}",
    )


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    source = grid_source(
        cfg.source,
        lambda net, world: GroupSpec(
            hidden=net["hidden"],
            horizon=net["horizon"],
            q_hidden=cfg.agent.q_hidden,
            world=world,
            schedule=cfg.schedule,
        ),
    )
    data = {"world": source.worlds, "agent": agent_params(cfg.agent)}
    s = cfg.schedule
    return Plan(
        groups=source.groups,
        data=data,
        metric_names=METRICS,
        passes=s.training_episodes + s.greedy_episodes,
        eval_every=s.epoch,
        chunk_passes=s.chunk_episodes,
        configurations=source.configurations,
        unit="episode",
    )


def init(spec: GroupSpec, row, data):
    """Per-agent state: Q network, its velocity, the best distance so far."""
    key = common.experiment_key(spec.schedule.root_seed, row["config_id"], row["seed"])
    q = rl.init_q(jax.random.fold_in(key, 0), gw.N_IN + spec.hidden, spec.q_hidden, gw.N_ACTIONS)
    return {"q": q, "velocity": jax.tree.map(jnp.zeros_like, q), "best": jnp.int32(0)}


def block(spec: GroupSpec, state, row, data, eval_index):
    """One epoch of `spec.schedule.epoch` episodes. Returns `(state, metrics)`, the means
    over the epoch of distance, completion, cells moved and episode length."""
    s = spec.schedule
    key = jax.random.fold_in(common.experiment_key(s.root_seed, row["config_id"], row["seed"]), 1)
    world = data["world"][row["seed"]]
    path = gw.make_paths(spec.world)["original"]
    net = row["net"]

    def one_episode(carry, i):
        q, velocity, best = carry
        episode = eval_index * s.epoch + i
        training = episode < s.training_episodes
        q, velocity, stats = grid_path.q_episode(
            jax.random.fold_in(key, episode),
            q,
            velocity,
            net,
            world,
            path,
            spec.world,
            data["agent"],
            best,
            explore=training,
            learn=training | s.learn_while_greedy,
            end_on_error=training | s.greedy_ends_on_error,
            max_steps=s.max_steps,
        )
        best = jnp.where(training, jnp.maximum(best, stats["distance"]), best)
        values = jnp.stack(
            [
                stats["distance"].astype(jnp.float32),
                stats["completed"].astype(jnp.float32),
                stats["moved"].astype(jnp.float32),
                stats["steps"].astype(jnp.float32),
            ]
        )
        return (q, velocity, best), values

    carry = (state["q"], state["velocity"], state["best"])
    (q, velocity, best), values = jax.lax.scan(one_episode, carry, jnp.arange(s.epoch))
    return {"q": q, "velocity": velocity, "best": best}, values.mean(axis=0)
