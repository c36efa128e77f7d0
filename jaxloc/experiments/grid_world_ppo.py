"""PPO on the prediction-error reward in the grid world (beyond the thesis): one agent
per 10-step network of a finished grid-world run, trained with `jaxloc.learners.ppo` on
`GridFollow` and evaluated greedily like the Q-learning sweep (`learner_common`)."""

from __future__ import annotations

import dataclasses

from jaxloc.experiments import learner_common
from jaxloc.experiments.learner_common import GRID, PPO, ScheduleSection, TaskSection
from jaxloc.experiments.rl_common import SourceSection
from jaxloc.learners.ppo import PPOConfig
from jaxloc.tasks.anticipation import Thresholds

METRICS = learner_common.METRICS
EXTRA_FILES = learner_common.EXTRA_FILES
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class Config:
    source: SourceSection = SourceSection()
    schedule: ScheduleSection = ScheduleSection()
    reward: Thresholds = Thresholds()  # protocol §3's thresholds, as in grid_world_rl
    task: TaskSection = TaskSection()
    ppo: PPOConfig = PPOConfig()  # `num_updates` is the run's length


def validate(cfg: Config) -> None:
    learner_common.validate_grid(cfg, cfg.ppo.num_updates)


def make_plan(cfg: Config):
    return learner_common.make_grid_plan(cfg, cfg.ppo, cfg.ppo.num_updates, unit="update")


def init(spec, row, data):
    return learner_common.init(PPO, GRID, spec, row, data)


def block(spec, state, row, data, eval_index):
    return learner_common.block(PPO, GRID, spec, state, row, data, eval_index)
