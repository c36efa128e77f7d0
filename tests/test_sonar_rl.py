"""Sonar Q-learning on the networks of a tiny sonar run: it runs, reports per epoch, drives
greedily from the perturbed starts, and refuses a missing source."""

import json

import numpy as np
import pytest
from sweep_helpers import run_tiny
from test_sonar_sweep import TINY_SONAR

from jaxloc import sweep


@pytest.fixture(scope="module")
def source_run(tmp_path_factory):
    return run_tiny("sonar", TINY_SONAR, tmp_path_factory.mktemp("sonar"))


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
