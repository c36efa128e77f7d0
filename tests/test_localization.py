"""Localization analysis: the probe and the position score against known answers, the
teacher's path index, and the CLI on a tiny grid-world run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import localization
from jaxloc.envs import grid_world as gw


def test_probe_matches_weighted_least_squares():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(300, 5)).astype(np.float32) * [1, 10, 0.1, 3, 1]
    target = (
        features @ np.array([1.0, -0.2, 4.0, 0.5, 0.0]) + 2.0 + 0.1 * rng.normal(size=300)
    ).astype(np.float32)
    weight = (rng.uniform(size=300) < 0.7).astype(np.float32)
    probe = localization.fit_probe(
        jnp.asarray(features), jnp.asarray(target), jnp.asarray(weight), ridge=0.0
    )
    kept = weight > 0
    design = np.c_[features[kept], np.ones(kept.sum())]
    coef, *_ = np.linalg.lstsq(design.astype(np.float64), target[kept], rcond=None)
    prediction = design @ coef
    r2, rmse = localization.probe_error(
        probe, jnp.asarray(features), jnp.asarray(target), jnp.asarray(weight)
    )
    residual = target[kept] - prediction
    np.testing.assert_allclose(rmse, np.sqrt(np.mean(residual**2)), rtol=1e-3)
    expected_r2 = 1 - np.sum(residual**2) / np.sum((target[kept] - target[kept].mean()) ** 2)
    np.testing.assert_allclose(r2, expected_r2, rtol=1e-4)


def test_position_score_known_answers():
    position = np.repeat(np.arange(20), 50)
    rng = np.random.default_rng(1)
    place_cell = np.sin(position / 3.0)  # a function of position alone: score 1
    noise = rng.normal(size=position.size)  # independent of position: score about 20 / 1000
    hidden = jnp.asarray(np.stack([place_cell, noise], axis=1), jnp.float32)
    score = localization.selectivity(hidden, jnp.asarray(position), jnp.ones(position.size), 20)
    np.testing.assert_allclose(score[0], 1.0, atol=1e-5)
    assert score[1] < 0.05


def test_leaving_step():
    original = np.array([[0, 0], [0, 1], [0, 2]])
    overlapping = np.array([[0, 0], [0, 1], [1, 1], [2, 1]])
    index = np.array([0, 1, 1, 2, 3, -1])
    assert localization.leaving_step(index, 5, overlapping, original) == 3
    assert localization.leaving_step(np.array([0, 1, -1]), 2, overlapping, original) == 2


def test_teacher_index_follows_the_robot():
    gp = gw.GridWorldParams(sensor_noise=0.0)
    world = gw.make_world(jax.random.key(0), gp)
    path = gw.make_paths(gp)["original"]
    key = jax.random.key(4)
    x, n = gw.teacher_log(key, world, path, gp)
    x2, n2, index = gw.teacher_log(key, world, path, gp, with_index=True)
    np.testing.assert_array_equal(x, x2)
    assert int(n) == int(n2)
    n, index = int(n), np.asarray(index)
    assert index[0] == 0 and index[n - 1] == len(path) - 1 and np.all(index[n:] == -1)
    assert set(np.diff(index[:n])) <= {0, 1}
    cells = path[index[:n]]
    np.testing.assert_allclose(x2[:n, :3], np.asarray(world)[cells[:, 0], cells[:, 1]], atol=1e-6)


@pytest.fixture(scope="module")
def tiny_run(tiny_grid_run):
    return tiny_grid_run


def test_cli_writes_scores_traces_and_figures(tiny_run, tmp_path, capsys):
    out = tmp_path / "loc"
    args = ["--source", str(tiny_run), "--out", str(out), "--hidden", "5", "--train-logs", "2"]
    assert localization.main(args) == 0
    probe = json.loads((out / "probe.json").read_text())
    assert len(probe["configurations"]) == 4 and len(probe["networks"]) == 8
    for entry in probe["networks"]:
        # The probe's numbers are checked in test_probe_matches_weighted_least_squares;
        # here, that every network has them.
        assert all(np.isfinite(entry[k]) for k in localization.SCORES)
    for name in ("offline_per_step", "online_per_step", "hidden_units", "probe"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 10_000
    with np.load(out / "steps.npz") as steps:
        assert steps["offline_terms"].shape[1] == 3 and len(steps["paths"]) == 6
        # The traces name the networks they picture (the figures' titles say so).
        assert (int(steps["seed"]), int(steps["hidden"]), int(steps["train_logs"])) == (0, 5, 2)
    before = (out / "probe.json").read_bytes()
    assert localization.main(args) == 2  # never overwritten without --force
    assert "already holds results" in capsys.readouterr().err
    assert (out / "probe.json").read_bytes() == before


def test_cli_refuses_what_it_cannot_do(tiny_run, tmp_path, capsys):
    assert (
        localization.main(["--source", str(tmp_path / "none"), "--out", str(tmp_path / "a")]) == 2
    )
    assert "python -m jaxloc.sweep grid_world" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()


def test_cli_checks_everything_before_analysing(tiny_run, tmp_path, capsys):
    (tmp_path / "file").write_text("precious")
    src = ["--source", str(tiny_run), "--hidden", "5", "--train-logs", "2"]
    for args, words in (
        ([*src, "--out", str(tmp_path / "file")], "exists and is not a folder"),
        ([*src, "--out", str(tiny_run)], "holds a sweep's run"),
        ([*src, "--hid", "5"], "unrecognized arguments: --hid"),  # no abbreviations
        (["--source", str(tiny_run), "--out", str(tmp_path / "b")], "nothing to picture"),
    ):
        assert localization.main(args) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and words in err, err
    assert (tmp_path / "file").read_text() == "precious"
    assert not (tmp_path / "b").exists() and not (tiny_run / "probe.json").exists()
