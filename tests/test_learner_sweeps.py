"""The grid_world_ppo and grid_world_dqn sweeps on the networks of a tiny grid-world run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxloc import sweep
from jaxloc.experiments import grid_world_dqn, grid_world_ppo, learner_common
from jaxloc.runtime import config
from jaxloc.runtime.program import Program

LEARNERS = {
    "grid_world_ppo": (
        grid_world_ppo,
        """[ppo]
num_envs = 2
num_steps = 8
num_updates = 8
update_epochs = 2
num_minibatches = 2
hidden = [8]""",
        2 * 8,  # environment steps per update
    ),
    "grid_world_dqn": (
        grid_world_dqn,
        """[dqn]
num_envs = 2
num_iterations = 8
buffer_size = 16
batch_size = 4
learning_starts = 4
target_period = 4
hidden = [8]""",
        2,
    ),
}


def sweep_file(source, tmp_path, learner_table: str, chunk_updates: int = 4) -> str:
    path = tmp_path / "learner.toml"
    path.write_text(
        f"""
[source]
results = "{source}"
horizons = [3]
[schedule]
eval_every = 2
chunk_updates = {chunk_updates}
attempts = 3
max_steps = 12
{learner_table}
"""
    )
    return str(path)


@pytest.mark.parametrize("name", LEARNERS)
def test_learner_sweep_runs_and_does_not_depend_on_the_strategy(name, tiny_grid_run, tmp_path):
    module, table, steps_per_update = LEARNERS[name]
    cfg_path = sweep_file(tiny_grid_run, tmp_path, table)
    out = tmp_path / "run"
    assert sweep.main([name, "--config", cfg_path, "--out", str(out), "--no-figures"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passes"] == 8
    # One agent per 3-step network of the source run: 2 log counts x 2 seeds.
    assert [c["horizon"] for c in summary["configurations"]] == [3] * 2
    saved = np.load(out / "metrics.npz")
    values = saved["metrics"]
    assert values.shape == (4, 4, len(learner_common.METRICS))
    names = list(saved["metric_names"])
    np.testing.assert_array_equal(
        values[:, :, names.index("env_steps")],
        np.broadcast_to(steps_per_update * np.array([2, 4, 6, 8]), (4, 4)),
    )
    completion = values[:, :, names.index("completion")]
    assert ((completion >= 0) & (completion <= 1)).all()
    # A greedy attempt ends by the step limit: its mean length is at most max_steps.
    steps = values[:, :, names.index("steps")]
    assert ((steps >= 1) & (steps <= 12)).all()
    distance = values[:, :, names.index("distance")]
    assert (distance >= 0).all() and np.isfinite(values).all()

    plan = module.make_plan(config.load(cfg_path, module.Config))
    program = Program(module, plan, ["map"] * len(plan.groups))
    states, chunks = program.init(), []
    for chunk in range(2):
        states, chunk_values = program.chunk(states, chunk * program.evals_per_chunk)
        chunks.append(np.concatenate(chunk_values))
    np.testing.assert_allclose(np.concatenate(chunks, axis=1), values, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "name, table, chunk_updates, message",
    [
        (
            "grid_world_ppo",
            "[ppo]\nnum_envs = 3\nnum_steps = 5\nnum_updates = 8\nnum_minibatches = 2",
            4,
            "[ppo]: num_minibatches (2) must divide num_envs * num_steps (15)",
        ),
        (
            "grid_world_dqn",
            "[dqn]\nnum_iterations = 8\nlearning_starts = 4\nbatch_size = 8",
            4,
            "[dqn]: learning_starts (4) must be at least batch_size (8)",
        ),
        (
            "grid_world_ppo",
            "[ppo]\nnum_updates = 6",
            4,
            "the updates (6) must be a multiple of schedule.chunk_updates (4)",
        ),
        (
            "grid_world_ppo",
            "[ppo]\nnum_updates = 8",
            3,
            "schedule.chunk_updates (3) must be a multiple of schedule.eval_every (2)",
        ),
        (
            "grid_world_dqn",
            '[task]\nreward_error = "delayed"',
            4,
            "task.reward_error must be one of online, offline, got 'delayed'",
        ),
    ],
)
def test_bad_settings_are_one_line_and_write_nothing(
    name, table, chunk_updates, message, tiny_grid_run, tmp_path, capsys
):
    cfg_path = sweep_file(tiny_grid_run, tmp_path, table, chunk_updates)
    out = tmp_path / "run"
    assert sweep.main([name, "--config", cfg_path, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()


def test_the_task_section_builds_the_environment():
    from jaxloc.experiments.learner_common import GRID, TaskSection
    from jaxloc.experiments.sonar_learner_common import SONAR

    for world in (GRID, SONAR):
        env = world.env(TaskSection(observe_hidden=False, reward_error="offline"))
        assert not env.observe_hidden and env.reward_error == "offline"
        assert world.env(TaskSection()).reward_error == "online"
