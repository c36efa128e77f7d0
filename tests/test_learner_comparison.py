"""`python -m jaxloc.learner_comparison` on made-up runs with known answers."""

from __future__ import annotations

import json

import numpy as np

from jaxloc import learner_comparison
from jaxloc.experiments import grid_world_imitation, learner_common, sonar_learner_common
from jaxloc.runtime import results

CONFS = [
    {"horizon": 10, "hidden": 20, "train_logs": 1},
    {"horizon": 10, "hidden": 80, "train_logs": 10},
]
SEEDS = 2


FINISHED = "2026-01-01T00:00:00+00:00"


def write_run(folder, names, values, passes, confs, source=None, wall=60.0):
    """A finished run: `values(config, seed) -> [n_evals, len(names)]`; `source`, the
    folder of the run it learned from."""
    folder.mkdir(parents=True)
    config_id = np.repeat(np.arange(len(confs)), SEEDS)
    seed = np.tile(np.arange(SEEDS), len(confs))
    metrics = np.stack([values(confs[c], s) for c, s in zip(config_id, seed)])
    arrays = results.metrics_arrays(metrics, names, passes, config_id, seed, confs)
    results.atomic_write_npz(folder / "metrics.npz", **arrays)
    record = {"wall_seconds": wall, "finished": FINISHED if source is None else "later"}
    if source is not None:
        record["source"] = {"folder": str(source), "finished": FINISHED}
    (folder / "provenance.json").write_text(json.dumps(record))
    return folder


def make_runs(tmp_path):
    source = write_run(
        tmp_path / "grid_world",
        ("control_distance", "control_completion"),
        # Predictive control: completion 0.5 for 80 hidden, 0.1 for 20, at the last evaluation.
        lambda c, s: np.array([[0.0, 0.0], [40.0 + s, 0.5 if c["hidden"] == 80 else 0.1]]),
        [100, 200],
        CONFS,
    )
    # Q-learning: two epochs of 100 episodes, 10 then 20 steps long: 3,000 steps in all.
    write_run(
        tmp_path / "grid_world_rl",
        ("distance", "completion", "moved", "steps"),
        lambda c, s: np.array([[5.0, 0.0, 5.0, 10.0], [50.0, 0.2 + 0.1 * s, 50.0, 20.0]]),
        [100, 200],
        CONFS,
        source,
    )
    # PPO, its configurations in another order: completion 0.9 at 4,096 steps.
    names = learner_common.METRICS

    def ppo(c, s):
        row = dict.fromkeys(names, 1.0)
        row.update(distance=60.0, completion=0.9, env_steps=4096.0)
        return np.array([[*dict(row, env_steps=2048.0, completion=0.0).values()], [*row.values()]])

    write_run(tmp_path / "grid_world_ppo", names, ppo, [1, 2], CONFS[::-1], source, wall=120.0)
    return source


def test_the_table_pairs_networks_and_reads_the_last_evaluation(tmp_path, capsys):
    make_runs(tmp_path)
    out = tmp_path / "comparison"
    assert learner_comparison.main(["--runs", str(tmp_path), "--out", str(out)]) == 0
    table = json.loads((out / "comparison.json").read_text())
    assert table["runs"].keys() == {"Q-learning", "PPO"}  # no DQN run: left out
    assert table["wall_seconds"] == {"Q-learning": 60.0, "PPO": 120.0}
    rows = {(r["hidden"], r["train_logs"]): r for r in table["configurations"]}
    assert set(rows) == {(20, 1), (80, 10)} and all(r["seeds"] == SEEDS for r in rows.values())
    m = rows[(80, 10)]["methods"]
    np.testing.assert_allclose(m["predictive control"]["completion"], [0.5, 0.0])
    np.testing.assert_allclose(m["predictive control"]["distance"], [40.5, 0.5])
    np.testing.assert_allclose(m["Q-learning"]["completion"], [0.25, 0.05], atol=1e-7)
    np.testing.assert_allclose(m["Q-learning"]["env_steps"], [3000.0, 0.0])
    np.testing.assert_allclose(m["PPO"]["completion"], [0.9, 0.0], atol=1e-7)
    np.testing.assert_allclose(m["PPO"]["env_steps"], [4096.0, 0.0])
    np.testing.assert_allclose(
        rows[(20, 1)]["methods"]["predictive control"]["completion"], [0.1, 0.0], atol=1e-7
    )
    text = (out / "comparison.md").read_text()
    assert "| 80 | 10 | 2 | 50.0 ± 0.0 | 25.0 ± 5.0 | 90.0 ± 0.0 |" in text
    assert (out / "figures" / "comparison.png").stat().st_size > 0
    # The results are not replaced without --force.
    assert learner_comparison.main(["--runs", str(tmp_path), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


def test_a_learner_without_environment_steps_counts_none(tmp_path):
    """Imitation takes no environment step: it enters with 0 of them, and the figure draws
    its final completion as a level."""
    source = make_runs(tmp_path)
    names = grid_world_imitation.METRICS

    def fitted(c, s):
        row = dict.fromkeys(names, 1.0)
        row.update(distance=70.0, completion=0.7 + 0.1 * s)
        return np.array([[*dict(row, completion=0.0).values()], [*row.values()]])

    write_run(tmp_path / "grid_world_imitation", names, fitted, [250, 500], CONFS, source)
    out = tmp_path / "comparison"
    assert learner_comparison.main(["--runs", str(tmp_path), "--out", str(out)]) == 0
    table = json.loads((out / "comparison.json").read_text())
    assert table["runs"].keys() == {"Q-learning", "PPO", "imitation"}
    m = {(r["hidden"], r["train_logs"]): r for r in table["configurations"]}[(80, 10)]["methods"]
    np.testing.assert_allclose(m["imitation"]["completion"], [0.75, 0.05], atol=1e-7)
    np.testing.assert_allclose(m["imitation"]["env_steps"], [0.0, 0.0])
    assert (out / "figures" / "comparison.png").stat().st_size > 0


def test_runs_on_different_networks_are_refused(tmp_path, capsys):
    make_runs(tmp_path)
    record = json.loads((tmp_path / "grid_world_ppo" / "provenance.json").read_text())
    record["source"]["finished"] = "2027-01-01T00:00:00+00:00"
    (tmp_path / "grid_world_ppo" / "provenance.json").write_text(json.dumps(record))
    out = tmp_path / "comparison"
    assert learner_comparison.main(["--runs", str(tmp_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "different grid-world runs" in err, err
    assert not out.exists()


def test_no_runs_is_one_line(tmp_path, capsys):
    assert learner_comparison.main(["--runs", str(tmp_path), "--quick"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no finished learner run" in err, err


def test_a_source_that_is_not_theirs_is_refused(tmp_path, capsys):
    make_runs(tmp_path)
    other = write_run(
        tmp_path / "other", ("control_completion",), lambda c, s: np.zeros((1, 1)), [1], CONFS
    )
    (other / "provenance.json").write_text(json.dumps({"finished": "2027-01-01T00:00:00+00:00"}))
    out = tmp_path / "comparison"
    argv = ["--runs", str(tmp_path), "--out", str(out), "--source", str(other)]
    assert learner_comparison.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--source" in err and str(other) in err, err
    assert not out.exists()


SONAR_CONFS = [{"horizon": 80, "hidden": 80}]
STARTS = 30


def make_sonar_runs(tmp_path):
    source = tmp_path / "sonar"
    source.mkdir()
    (source / "provenance.json").write_text(json.dumps({"finished": FINISHED}))
    per_seed = [
        {"seed": s, "replay_first_corner_missed": 23, "replay_arrivals": 2,
         "predictive_first_corner_missed": 18 + 6 * s, "predictive_arrivals": s}
        for s in range(SEEDS)
    ]  # fmt: skip
    control = {"starts": STARTS, "network": {"horizon": 80, "hidden": 80}, "per_seed": per_seed}
    (source / "control.json").write_text(json.dumps(control))
    # Q-learning: two epochs of 100 episodes, 10 then 20 steps long; one greedy evaluation.
    rl = write_run(
        tmp_path / "sonar_rl",
        ("steps", "arrived", "collisions", "ended_by_error"),
        lambda c, s: np.array([[10.0, 0, 0, 0], [20.0, 0, 0, 0]]),
        [100, 200],
        SONAR_CONFS,
        source,
    )
    agents = [{"seed": s, "first_corner_missed": 27 - 3 * s, "arrivals": s} for s in range(SEEDS)]
    (rl / "greedy.json").write_text(json.dumps({"starts": STARTS, "per_agent": agents}))
    names = sonar_learner_common.METRICS

    def ppo(c, s):  # the first corner from 12 starts, then from 15 (seed 0) or 21 (seed 1)
        row = dict.fromkeys(names, 0.0)
        first = dict(row, first_corner=0.4, env_steps=2048.0)
        last = dict(row, first_corner=0.5 + 0.2 * s, completion=0.1, env_steps=4096.0)
        return np.array([[*first.values()], [*last.values()]])

    write_run(tmp_path / "sonar_ppo", names, ppo, [1, 2], SONAR_CONFS, source, wall=120.0)


def test_the_sonar_table_sets_learners_beside_replay_and_control(tmp_path):
    make_sonar_runs(tmp_path)  # the source is RUNS/sonar, the default
    out = tmp_path / "comparison"
    assert learner_comparison.main(["sonar", "--runs", str(tmp_path), "--out", str(out)]) == 0
    table = json.loads((out / "comparison.json").read_text())
    assert table["runs"].keys() == {"Q-learning", "PPO"}
    (row,) = table["configurations"]
    assert (row["hidden"], row["horizon"], row["seeds"]) == (80, 80, SEEDS)
    m = row["methods"]
    np.testing.assert_allclose(m["replay"]["first_corner"], [7 / 30, 0.0], atol=1e-12)
    np.testing.assert_allclose(m["predictive control"]["first_corner"], [9 / 30, 3 / 30])
    np.testing.assert_allclose(m["predictive control"]["arrived"], [0.5 / 30, 0.5 / 30])
    np.testing.assert_allclose(m["Q-learning"]["first_corner"], [4.5 / 30, 1.5 / 30])
    np.testing.assert_allclose(m["Q-learning"]["env_steps"], [3000.0, 0.0])
    np.testing.assert_allclose(m["PPO"]["first_corner"], [0.6, 0.1], atol=1e-7)
    np.testing.assert_allclose(m["PPO"]["arrived"], [0.1, 0.0], atol=1e-7)
    text = (out / "comparison.md").read_text()
    assert "| hidden | horizon | seeds | replay | predictive control | Q-learning | PPO |" in text
    assert "| 80 | 80 | 2 | 23.3 ± 0.0 | 30.0 ± 10.0 | 15.0 ± 5.0 | 60.0 ± 10.0 |" in text
    assert (out / "figures" / "comparison.png").stat().st_size > 0
