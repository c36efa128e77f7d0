"""PPO on the prediction-error reward, started from the imitation policy and held near it
(beyond the thesis): one agent per 10-step network of a finished grid-world run. Its
actor starts as the policy `grid_world_imitation` fits to the network's own training logs
(the same keys, so the same bits as that sweep's final policy), its critic fresh; with
`ppo.anchor_coef > 0` the loss adds that times the mean KL(policy || imitation policy),
so that the reward cannot undo what imitation learned without paying for it. Trained on
`GridFollow` and scored as `grid_world_ppo` (`learner_common`).
"""

from __future__ import annotations

import dataclasses

from jaxloc.experiments import grid_world_imitation, learner_common
from jaxloc.experiments.learner_common import GRID, PPO, LearnerKind, ScheduleSection, TaskSection
from jaxloc.experiments.rl_common import SourceSection
from jaxloc.learners import ppo
from jaxloc.learners.imitation import ImitationConfig
from jaxloc.learners.ppo import PPOConfig
from jaxloc.runtime.config import require
from jaxloc.tasks.anticipation import Thresholds

METRICS = learner_common.METRICS
EXTRA_FILES: tuple[str, ...] = ()
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class Learners:
    """A group's learner: the imitation that gives the start and anchor, then PPO."""

    imitation: ImitationConfig
    ppo: PPOConfig


ANCHORED = LearnerKind(
    make=lambda c, env: ppo.make_learner(c.ppo, env),
    policy=PPO.policy,
    steps=lambda c: PPO.steps(c.ppo),
)


@dataclasses.dataclass(frozen=True)
class Config:
    source: SourceSection = SourceSection()
    schedule: ScheduleSection = ScheduleSection()
    reward: Thresholds = Thresholds()  # protocol §3's thresholds, as in grid_world_ppo
    task: TaskSection = TaskSection()
    imitation: ImitationConfig = ImitationConfig()  # the start, as grid_world_imitation's
    ppo: PPOConfig = PPOConfig(anchor_coef=1.0)  # `num_updates` is the run's length


def validate(cfg: Config) -> None:
    learner_common.validate_grid(cfg, cfg.ppo.num_updates)
    require(
        cfg.imitation.hidden == cfg.ppo.hidden,
        f"imitation.hidden {list(cfg.imitation.hidden)} must be ppo.hidden "
        f"{list(cfg.ppo.hidden)}: the actor starts as the imitation policy",
    )


def make_plan(cfg: Config):
    validate(cfg)
    learners = Learners(imitation=cfg.imitation, ppo=cfg.ppo)
    return learner_common.make_grid_plan(
        cfg, learners, cfg.ppo.num_updates, unit="update", demonstrations=True
    )


def init(spec, row, data):
    imitated = dataclasses.replace(spec, learner=spec.learner.imitation)
    actor = grid_world_imitation.fitted_policy(imitated, row, data, spec.learner.imitation)
    learner = ANCHORED.make(spec.learner, GRID.env(spec.task))
    key = learner_common.agent_key(spec, row, 3)  # its own stream: 0 and 1 fit the actor
    return learner.init(key, GRID.task_params(spec, row, data), actor=actor)


def block(spec, state, row, data, eval_index):
    return learner_common.block(ANCHORED, GRID, spec, state, row, data, eval_index)
