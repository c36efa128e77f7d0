"""DQN on the prediction-error reward for the sonar robot (beyond the thesis): one agent
per longest-horizon, largest network of a finished sonar run, trained with
`jaxloc.learners.dqn` on `SonarFollow` and evaluated greedily from the sonar run's
perturbed starts (`sonar_learner_common`)."""

from __future__ import annotations

import dataclasses

from jaxloc.experiments import learner_common, sonar_learner_common
from jaxloc.experiments.learner_common import DQN, TaskSection
from jaxloc.experiments.sonar_learner_common import SONAR, ScheduleSection, SourceSection
from jaxloc.learners.dqn import DQNConfig
from jaxloc.tasks.anticipation import Thresholds
from jaxloc.tasks.sonar_follow import SONAR_THRESHOLDS

METRICS = sonar_learner_common.METRICS
EXTRA_FILES = learner_common.EXTRA_FILES
finish = None  # writes nothing besides the common result files
configurations = None  # its configurations are those of the source run


@dataclasses.dataclass(frozen=True)
class Config:
    source: SourceSection = SourceSection()
    schedule: ScheduleSection = ScheduleSection()
    reward: Thresholds = SONAR_THRESHOLDS  # protocol §4's, as in sonar_rl
    task: TaskSection = TaskSection()
    dqn: DQNConfig = DQNConfig()  # `num_iterations` is the run's length


def validate(cfg: Config) -> None:
    sonar_learner_common.validate(cfg, cfg.dqn.num_iterations)


def make_plan(cfg: Config):
    return sonar_learner_common.make_plan(cfg, cfg.dqn, cfg.dqn.num_iterations, unit="iteration")


def init(spec, row, data):
    return learner_common.init(DQN, SONAR, spec, row, data)


def block(spec, state, row, data, eval_index):
    return learner_common.block(DQN, SONAR, spec, state, row, data, eval_index)
