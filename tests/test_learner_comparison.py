"""`python -m jaxloc.learner_comparison` on made-up runs with known answers."""

from __future__ import annotations

import json

import numpy as np

from jaxloc import learner_comparison
from jaxloc.experiments import learner_common
from jaxloc.runtime import results

CONFS = [
    {"horizon": 10, "hidden": 20, "train_logs": 1},
    {"horizon": 10, "hidden": 80, "train_logs": 10},
]
SEEDS = 2


def write_run(folder, names, values, passes, confs, source=None, wall=60.0):
    """A finished run: `values(config, seed) -> [n_evals, len(names)]`."""
    folder.mkdir(parents=True)
    config_id = np.repeat(np.arange(len(confs)), SEEDS)
    seed = np.tile(np.arange(SEEDS), len(confs))
    metrics = np.stack([values(confs[c], s) for c, s in zip(config_id, seed)])
    arrays = results.metrics_arrays(metrics, names, passes, config_id, seed, confs)
    results.atomic_write_npz(folder / "metrics.npz", **arrays)
    record = {"wall_seconds": wall}
    if source is not None:
        record["source"] = {"folder": str(source), "finished": "2026-01-01T00:00:00+00:00"}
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
