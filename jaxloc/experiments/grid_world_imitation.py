"""Imitation over the anticipation network's state in the grid world (beyond the thesis):
one policy per 10-step network of a finished grid-world run, fitted by
`jaxloc.learners.imitation` to the teacher's commands along the training logs that
network learned from (its first `train_logs` logs), observed as `GridFollow` observes
them. It takes no environment step. Every `schedule.eval_every` updates it is scored by
the greedy attempts of the other learners' sweeps (`learner_common.GRID`: the same
starts, keys and end rules).

Keys as in `learner_common`: `fold_in(fold_in(root, config_id), seed)`, then 0 for the
policy's start, 1 and the update number for each minibatch, 2 and the evaluation number
for each evaluation.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxloc.experiments import learner_common
from jaxloc.experiments.learner_common import GRID, ScheduleSection, TaskSection
from jaxloc.experiments.rl_common import SourceSection
from jaxloc.learners import imitation
from jaxloc.learners.imitation import ImitationConfig
from jaxloc.tasks.anticipation import Thresholds

# The greedy evaluation's means, then the minibatches' mean loss and accuracy (the share
# of demonstrated steps where the policy's command is the teacher's).
METRICS = learner_common.GRID_GREEDY + ("train_loss", "train_accuracy")
EXTRA_FILES: tuple[str, ...] = ()
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class Config:
    source: SourceSection = SourceSection()
    schedule: ScheduleSection = ScheduleSection()
    reward: Thresholds = Thresholds()  # the evaluation's task, as the other learners'
    task: TaskSection = TaskSection()  # what the policy observes
    imitation: ImitationConfig = ImitationConfig()  # `num_updates` is the run's length


def validate(cfg: Config) -> None:
    learner_common.validate_grid(cfg, cfg.imitation.num_updates)


def make_plan(cfg: Config):
    plan = learner_common.make_grid_plan(
        cfg, cfg.imitation, cfg.imitation.num_updates, unit="update", demonstrations=True
    )
    return dataclasses.replace(plan, metric_names=METRICS)


def _env(spec):
    return GRID.env(spec.task)


def demonstrations(spec, row, data) -> imitation.Demonstrations:
    """The teacher's steps along the network's own training logs, as the task observes
    them; the seed's other logs and the steps past each log's end weigh 0."""
    x, length = data["train_x"][row["seed"]], data["train_len"][row["seed"]]
    obs, action, valid = _env(spec).demonstrations(row["net"], x, length)
    used = jnp.arange(x.shape[0])[:, None] < row["train_logs"]
    weight = (valid & used).astype(jnp.float32)
    flat = lambda a: a.reshape(-1, *a.shape[2:])  # noqa: E731
    return imitation.Demonstrations(flat(obs), flat(action), flat(weight))


def _learner(spec, row, data, config: ImitationConfig):
    params = GRID.task_params(spec, row, data)
    n_obs = _env(spec).observation_space(params).shape[0]
    return imitation.make_learner(config, n_obs, _env(spec).num_actions), params


def _updates(learner, spec, row, demos, state, first: int, count: int):
    """`count` minibatch steps from update number `first`, each with its own key."""
    update_key = learner_common.agent_key(spec, row, 1)

    def one_update(runner, i):
        return learner.update(runner, jax.random.fold_in(update_key, first + i), demos)

    return jax.lax.scan(one_update, state, jnp.arange(count))


def init(spec, row, data):
    learner, _ = _learner(spec, row, data, spec.learner)
    return learner.init(learner_common.agent_key(spec, row, 0), None)


def fitted_policy(spec, row, data, config: ImitationConfig):
    """The policy this sweep fits with `config` after its `num_updates` updates, with
    the sweep's keys: the same bits as its final state (for the sweeps that start from
    it)."""
    learner, _ = _learner(spec, row, data, config)
    state = learner.init(learner_common.agent_key(spec, row, 0), None)
    demos = demonstrations(spec, row, data)
    state, _ = _updates(learner, spec, row, demos, state, 0, config.num_updates)
    return state.params


def block(spec, state, row, data, eval_index):
    """`schedule.eval_every` minibatch steps, then the greedy evaluation: `(state,
    metrics)` in `METRICS` order."""
    s = spec.schedule
    learner, params = _learner(spec, row, data, spec.learner)
    demos = demonstrations(spec, row, data)
    first = eval_index * s.eval_every
    state, fitted = _updates(learner, spec, row, demos, state, first, s.eval_every)
    key = jax.random.fold_in(learner_common.agent_key(spec, row, 2), eval_index)
    policy = imitation.greedy_policy(state.params)
    greedy = GRID.evaluate(key, policy, _env(spec), params, spec, data)
    values = [greedy[name] for name in GRID.greedy]
    values += [fitted["loss"].mean(), fitted["accuracy"].mean()]
    return state, jnp.stack(values)
