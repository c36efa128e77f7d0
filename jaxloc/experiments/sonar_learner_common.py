"""The sonar robot as a world of the modern learners' sweeps (beyond the thesis): one
agent per longest-horizon, largest network of a finished sonar run (as the sonar
Q-learning sweep), which learns `jaxloc.tasks.sonar_follow.SonarFollow` on the training
route. Every training episode starts from one of `schedule.training_starts` draws of the
perturbed-start distribution; every evaluation drives greedily once from each of the
sonar run's own perturbed starts, those its predictive control and replay drove from.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxloc.envs import hospital
from jaxloc.experiments import common, learner_common
from jaxloc.experiments import sonar as source_sweep
from jaxloc.experiments.learner_common import GroupSpec, World
from jaxloc.learners import evaluate
from jaxloc.runtime import results
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Group, Plan
from jaxloc.tasks.sonar_follow import SonarFollow, route_marks

# Means over the sonar run's perturbed starts: marks passed (`route_marks`: 1 is "first
# corner made"), the fraction past the first corner, arrivals, and steps.
GREEDY = ("distance", "first_corner", "completion", "steps")
METRICS = GREEDY + learner_common.TRAIN_METRICS


@dataclasses.dataclass(frozen=True)
class SourceSection:
    results: str = "results/sonar"  # a finished sonar run (relative to the repo)


@dataclasses.dataclass(frozen=True)
class ScheduleSection:
    eval_every: int = 25  # updates per reported point (one greedy evaluation)
    chunk_updates: int = 100  # one checkpoint per chunk
    max_steps: int = 700  # an episode's step limit, as in the sonar Q-learning
    greedy_ends_on_error: bool = False  # the thesis: the error limit ends no greedy drive
    training_starts: int = 1024  # [ours] draws of the perturbed starts training uses
    root_seed: int = 0


def validate(cfg, updates: int) -> None:
    learner_common.validate(cfg, updates)
    n = cfg.schedule.training_starts
    require(n > 0, f"schedule.training_starts must be > 0, got {n}")
    source_sweep.check_finished_run(results.source_folder(cfg.source.results))


def make_plan(cfg, learner_config, updates: int, unit: str) -> Plan:
    validate(cfg, updates)
    source_cfg, network, rows = source_sweep.largest_networks(
        results.source_folder(cfg.source.results)
    )
    n, h = network["horizon"], network["hidden"]
    s = cfg.schedule
    # Drawn from their own stream of the source run's data key [ours].
    key = jax.random.fold_in(common.data_key(source_cfg.sweep.root_seed, 0), 300)
    route = hospital.routes()["training"]
    data = {
        "coder": source_sweep.make_data(source_cfg)["autoencoder"],
        "walls": jnp.asarray(source_sweep.walls(source_cfg)),
        "training_starts": source_sweep.perturbed_starts(
            source_cfg.control, key, s.training_starts
        ),
        "starts": jnp.asarray(source_sweep.control_starts(source_cfg)),
        "marks": jnp.asarray(route_marks(route)),
        "mark_radius": jnp.float32(source_cfg.control.corner_radius),
        "robot": source_sweep.sonar_params(source_cfg.robot),
        "reward": cfg.reward,
    }
    spec = GroupSpec(
        hidden=h,
        horizon=n,
        learner=learner_config,
        schedule=s,
        task=cfg.task,
        world=None,
    )
    return Plan(
        groups=(Group(name=f"n{n}_h{h}", static=spec, rows=rows),),
        data=data,
        metric_names=METRICS,
        passes=updates,
        eval_every=s.eval_every,
        chunk_passes=s.chunk_updates,
        configurations=(network,),
        unit=unit,
    )


def task_params(spec: GroupSpec, row, data):
    """The agent's task: the hospital, the training starts, the coder and its network."""
    return SonarFollow.params_for(
        data["walls"],
        data["training_starts"],
        data["coder"],
        row["net"],
        data["marks"],
        mark_radius=data["mark_radius"],
        thresholds=data["reward"],
        robot=data["robot"],
        max_steps_in_episode=spec.schedule.max_steps,
    )


def greedy_from_the_starts(key, policy, env, params, spec: GroupSpec, data) -> dict:
    """One greedy drive from each of the sonar run's perturbed starts: the means of
    `GREEDY`."""
    starts = data["starts"]

    def from_start(start, k):
        fixed = params.replace(starts=start[None])
        s = spec.schedule
        return evaluate.greedy_attempts(
            k, policy, env, fixed, 1, s.max_steps, s.greedy_ends_on_error
        )

    greedy = jax.vmap(from_start)(starts, jax.random.split(key, starts.shape[0]))
    greedy = jax.tree.map(lambda v: v[:, 0], greedy)
    return {
        "distance": greedy["distance"].mean(dtype=jnp.float32),
        "first_corner": (greedy["distance"] >= 1).mean(dtype=jnp.float32),
        "completion": greedy["completed"].mean(dtype=jnp.float32),
        "steps": greedy["steps"].mean(dtype=jnp.float32),
    }


SONAR = World(
    env=lambda task: SonarFollow(**task.options()),
    task_params=task_params,
    evaluate=greedy_from_the_starts,
    greedy=GREEDY,
)
