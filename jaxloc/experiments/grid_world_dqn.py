"""DQN on the prediction-error reward in the grid world (beyond the thesis): one agent
per 10-step network of a finished grid-world run, trained with `jaxloc.learners.dqn` on
`GridFollow` and evaluated greedily like the Q-learning sweep (`learner_common`). An
update is one DQN iteration: a step of every environment and one gradient step."""

from __future__ import annotations

import dataclasses

from jaxloc.experiments import learner_common
from jaxloc.experiments.learner_common import DQN, GRID, ScheduleSection, TaskSection
from jaxloc.experiments.rl_common import SourceSection
from jaxloc.learners.dqn import DQNConfig
from jaxloc.tasks.anticipation import Thresholds

METRICS = learner_common.METRICS
EXTRA_FILES = learner_common.EXTRA_FILES
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class Config:
    source: SourceSection = SourceSection()
    schedule: ScheduleSection = ScheduleSection(eval_every=2_500, chunk_updates=10_000)
    reward: Thresholds = Thresholds()  # protocol §3's thresholds, as in grid_world_rl
    task: TaskSection = TaskSection()
    dqn: DQNConfig = DQNConfig()  # `num_iterations` is the run's length


def validate(cfg: Config) -> None:
    learner_common.validate_grid(cfg, cfg.dqn.num_iterations)


def make_plan(cfg: Config):
    return learner_common.make_grid_plan(cfg, cfg.dqn, cfg.dqn.num_iterations, unit="iteration")


def init(spec, row, data):
    return learner_common.init(DQN, GRID, spec, row, data)


def block(spec, state, row, data, eval_index):
    return learner_common.block(DQN, GRID, spec, state, row, data, eval_index)
