"""Sonar Q-learning, PPO and DQN on the networks of a tiny sonar run: they run, report
per evaluation, drive greedily from the perturbed starts, and refuse a missing source or
bad settings."""

import json
import shutil

import numpy as np
import pytest

from jaxloc import ablation, sweep
from jaxloc.experiments import sonar_learner_common, sonar_rl
from jaxloc.runtime import runs
from jaxloc.runtime.config import ConfigError


@pytest.fixture(scope="module")
def source_run(tiny_sonar_run):
    return tiny_sonar_run


def rl_file(tmp_path, source):
    path = tmp_path / "rl.toml"
    path.write_text(f"""
[source]
results = "{source}"
[schedule]
episodes = 40
epoch = 20
chunk_episodes = 20
max_steps = 50
""")
    return path


def test_sonar_q_learning_runs_and_drives_greedily(source_run, tmp_path):
    out = tmp_path / "rl"
    assert (
        sweep.main(["sonar_rl", "--config", str(rl_file(tmp_path, source_run)), "--out", str(out)])
        == 0
    )
    saved = np.load(out / "metrics.npz")
    assert saved["metrics"].shape == (2, 2, 4)  # 2 agents, 2 epochs, 4 metrics
    steps = saved["metrics"][:, :, 0]
    assert np.all((steps >= 1) & (steps <= 50))
    greedy = json.loads((out / "greedy.json").read_text())
    assert greedy["starts"] == 3 and len(greedy["per_agent"]) == 2
    with np.load(out / "greedy.npz") as f:
        assert f["positions"].shape == (2, 3, 50, 2)
        assert np.all((f["steps"] >= 1) & (f["steps"] <= 50))
        np.testing.assert_allclose(f["starts"][:, :2], f["positions"][0, :, 0], atol=0.1)
    for name in ("q_learning", "greedy"):
        assert (out / "figures" / f"{name}.png").is_file()
    network, outcomes = sonar_rl.outcomes(out)
    assert network == {"horizon": 4, "hidden": 5}
    for k, values in outcomes.items():
        assert list(values) == [a[k] for a in greedy["per_agent"]], k


def test_sonar_q_learning_with_replay_stores_every_step_it_learns_from(
    source_run, tmp_path, capsys
):
    path = rl_file(tmp_path, source_run)
    path.write_text(path.read_text() + "[agent]\nreplay_batch = 4\nreplay_size = 5000\n")
    out = tmp_path / "rl"
    assert sweep.main(["sonar_rl", "--config", str(path), "--out", str(out)]) == 0
    cfg = sonar_rl.check_finished_run(out)
    (state,) = runs.final_states(out, cfg.schedule.episodes, cfg.schedule.chunk_episodes)
    steps = np.load(out / "metrics.npz")["metrics"][:, :, 0]  # mean steps per epoch
    # 40 episodes of at most 50 steps: every step is stored, none overwritten.
    np.testing.assert_allclose(state["replay"]["added"], steps.sum(axis=1) * 20, rtol=1e-5)
    assert (out / "greedy.json").is_file()

    path.write_text(path.read_text().replace("replay_batch = 4", "replay_batch = -1"))
    assert sweep.main(["sonar_rl", "--config", str(path), "--out", str(tmp_path / "bad")]) == 2
    assert "agent.replay_batch must be >= 0, got -1" in capsys.readouterr().err


def test_missing_sonar_run_names_the_command(tmp_path, capsys):
    out = tmp_path / "rl"
    assert (
        sweep.main(
            ["sonar_rl", "--config", str(rl_file(tmp_path, tmp_path / "none")), "--out", str(out)]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "python -m jaxloc.sweep sonar" in err and not out.exists()


SONAR_LEARNERS = {
    "sonar_ppo": (
        "[ppo]\nnum_envs = 2\nnum_steps = 8\nnum_updates = 4\nupdate_epochs = 2\n"
        "num_minibatches = 2\nhidden = [8]",
        2 * 8,  # environment steps per update
    ),
    "sonar_dqn": (
        "[dqn]\nnum_envs = 2\nnum_iterations = 4\nbuffer_size = 16\nbatch_size = 4\n"
        "learning_starts = 4\ntarget_period = 2\nhidden = [8]",
        2,
    ),
}


def learner_file(tmp_path, source, learner_table, training_starts=8):
    path = tmp_path / "learner.toml"
    path.write_text(f"""
[source]
results = "{source}"
[schedule]
eval_every = 2
chunk_updates = 2
max_steps = 30
training_starts = {training_starts}
{learner_table}
""")
    return path


@pytest.mark.parametrize("name", sorted(SONAR_LEARNERS))
def test_sonar_learners_run_and_drive_greedily_from_the_starts(name, source_run, tmp_path):
    table, steps_per_update = SONAR_LEARNERS[name]
    out = tmp_path / name
    assert (
        sweep.main(
            [name, "--config", str(learner_file(tmp_path, source_run, table)), "--out", str(out)]
        )
        == 0
    )
    saved = np.load(out / "metrics.npz")
    names = list(saved["metric_names"])
    assert names == list(sonar_learner_common.METRICS)
    values = saved["metrics"]
    assert values.shape == (2, 2, len(names))  # 2 agents (the tiny run's seeds), 2 evaluations
    got = {n: values[..., i] for i, n in enumerate(names)}
    np.testing.assert_array_equal(got["env_steps"][0], [2 * steps_per_update, 4 * steps_per_update])
    # One greedy drive from each of the 3 perturbed starts: fractions in thirds.
    for metric in ("first_corner", "completion"):
        np.testing.assert_allclose(got[metric] * 3, np.round(got[metric] * 3), atol=1e-5)
    assert ((got["distance"] >= 0) & (got["distance"] <= 3)).all()
    assert (got["first_corner"] <= (got["distance"] > 0)).all()
    assert ((got["steps"] >= 1) & (got["steps"] <= 30)).all()
    assert (out / "figures" / f"{name.removeprefix('sonar_')}.png").is_file()


def test_sonar_learners_refuse_bad_settings(source_run, tmp_path, capsys):
    table, _ = SONAR_LEARNERS["sonar_ppo"]
    path = learner_file(tmp_path, source_run, table, training_starts=0)
    out = tmp_path / "run"
    assert sweep.main(["sonar_ppo", "--config", str(path), "--out", str(out)]) == 2
    assert "schedule.training_starts must be > 0, got 0" in capsys.readouterr().err
    assert not out.exists()


def test_an_ablation_pairs_agents_through_paired_source_runs(source_run, tmp_path):
    """Variants of a sweep over networks may read different runs that share their seeds
    and configurations; `[quick.variants]` gives each its own `--quick` source, and the
    summary compares the greedy drives seed by seed."""
    twin = tmp_path / "twin"
    shutil.copytree(source_run, twin)  # the same networks, another run
    rl_file(tmp_path, source_run)
    path = tmp_path / "ablation.toml"
    text = f"""
sweep = "sonar_rl"
base = "rl.toml"
[variants.paper.source]
results = "{source_run}"
[variants.twin.source]
results = "{twin}"
[quick.variants.twin.source]
results = "{source_run}"
"""
    path.write_text(text)
    assert ablation.load(path).variants["twin"][1].source.results == str(twin)
    assert ablation.load(path, quick=True).variants["twin"][1].source.results == str(source_run)
    out = tmp_path / "out"
    assert ablation.main(["x", "--config", str(path), "--out", str(out), "--no-figures"]) == 0
    (entry,) = json.loads((out / "summary.json").read_text())["configurations"]
    greedy = json.loads((out / "paper" / "greedy.json").read_text())["per_agent"]
    paper, same = entry["outcomes"]["paper"], entry["outcomes"]["twin"]
    assert paper["first_corner_missed"]["mean"] == np.mean(
        [a["first_corner_missed"] for a in greedy]
    )
    for k in sonar_rl.OUTCOMES:  # the same networks and agent seeds: the same drives
        assert same[k]["mean"] == paper[k]["mean"] and same[k]["diff_mean"] == 0, k
        assert same[k]["higher"] == same[k]["lower"] == 0, k
    assert "After training:" in (out / "summary.md").read_text()

    # A source with other seeds breaks the pairing; a quick table must name a variant.
    saved = json.loads((twin / "config.json").read_text())
    saved["sweep"]["seeds"] = 3
    (twin / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="variant twin changes the seeds"):
        ablation.load(path)
    path.write_text(text + f'[quick.variants.nope.source]\nresults = "{source_run}"\n')
    with pytest.raises(ConfigError, match=r"\[quick.variants\] names no variant: \['nope'\]"):
        ablation.load(path, quick=True)
