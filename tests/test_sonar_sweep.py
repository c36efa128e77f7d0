"""The sonar sweep: one program equals separately run configurations, open-loop replay
reproduces the teacher, and the CLI writes the control outcomes and figures."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import sweep
from jaxloc.envs import hospital, sonar
from jaxloc.experiments import sonar as sonar_sweep
from jaxloc.models import elman
from jaxloc.runtime import config
from jaxloc.runtime.program import Program
from jaxloc.tasks import sonar_route

TINY_SONAR = """
[sweep]
seeds = 2
passes = 20
eval_every = 10
chunk_passes = 10
[grid]
horizons = [1, 4]
hidden = [3, 5]
[abstraction]
passes = 20
eval_every = 10
lr = 0.01
[control]
starts = 3
lookahead = 4
max_steps = 60
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("sonar") / "tiny.toml"
    path.write_text(TINY_SONAR)
    cfg = config.load(path, sonar_sweep.Config)
    return path, cfg, sonar_sweep.make_plan(cfg)


def run(plan, strategy="map"):
    program = Program(sonar_sweep, plan, [strategy] * len(plan.groups))
    states, chunks = program.init(), []
    for chunk in range(plan.passes // plan.chunk_passes):
        states, values = program.chunk(states, chunk * program.evals_per_chunk)
        chunks.append(values)
    return [np.concatenate([c[g] for c in chunks], axis=1) for g in range(len(plan.groups))]


def test_one_program_equals_separately_run_configurations(tiny):
    _, _, plan = tiny
    together = run(plan)
    for g, group in enumerate(plan.groups):
        alone = run(dataclasses.replace(plan, groups=(group,)), strategy="vmap")[0]
        np.testing.assert_allclose(together[g], alone, rtol=1e-6, atol=1e-6)
    train = np.concatenate(together)[:, :, sonar_sweep.METRICS.index("train")]
    assert np.all(train[:, -1] < train[:, 0])


def test_abstraction_reduces_its_error(tiny):
    _, _, plan = tiny
    curve = np.asarray(plan.data["abstraction_curve"])
    assert curve[-1] < curve[0]


def test_open_loop_replay_without_noise_retraces_the_teacher():
    sp = sonar.SonarParams(velocity_noise=0.0, angular_velocity_noise=0.0)
    walls = jnp.asarray(hospital.walls())
    route = jnp.asarray(hospital.routes()["training"])
    _, motor, poses, collisions, length = sonar.teacher_log(jax.random.key(0), route, walls, sp)
    commands = jnp.argmax(motor[:, -sonar.N_COMMANDS :], axis=1)
    n = int(length)
    driven, collided, arrived_at = sonar_route.drive(
        jax.random.key(1),
        poses[0],
        walls,
        sp,
        sonar_route.replay(commands, length),
        route[-1],
        arrive_radius=0.5,
        max_steps=n + 50,
    )
    # Row t of the log is the pose at t; the drive records the pose after step t, and
    # stops once within the arrival radius.
    arrived = int(arrived_at)
    assert arrived <= n
    np.testing.assert_allclose(driven[:arrived], poses[1 : arrived + 1], atol=1e-4)
    np.testing.assert_array_equal(
        driven[arrived:], np.repeat(driven[arrived - 1 : arrived], n + 50 - arrived, axis=0)
    )
    assert not bool(collided.any()) and not bool(collisions.any())


def test_perturbed_starts_follow_the_spec(tiny):
    _, cfg, _ = tiny
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, starts=500))
    starts = sonar_sweep.control_starts(cfg)
    nominal = hospital.start_pose(hospital.routes()["training"])  # facing east
    assert np.all(np.abs(starts[:, 2] - nominal[2]) <= np.deg2rad(4) + 1e-6)
    assert np.all(
        (starts[:, 0] - nominal[0] >= -0.5 - 1e-5) & (starts[:, 0] - nominal[0] <= 2.0 + 1e-5)
    )
    assert np.all(np.abs(starts[:, 1] - nominal[1]) <= 0.1 + 1e-5)
    np.testing.assert_array_equal(starts, sonar_sweep.control_starts(cfg))  # always the same


def test_perturbed_starts_move_along_the_nominal_heading(tiny):
    """Around a pose facing 120 degrees: the offsets along and across that heading stay
    in their ranges and reach both ends of them."""
    _, cfg, _ = tiny
    c = cfg.control
    nominal = np.array([3.0, -1.0, np.deg2rad(120.0)])
    starts = np.asarray(sonar_sweep.perturbed_starts(c, jax.random.key(3), 2000, nominal))
    d = starts[:, :2] - nominal[:2]
    heading = np.array([np.cos(nominal[2]), np.sin(nominal[2])])
    along, across = d @ heading, d @ np.array([-heading[1], heading[0]])
    assert along.min() >= -c.back - 1e-5 and along.max() <= c.forward + 1e-5
    assert along.min() < -0.9 * c.back and along.max() > 0.9 * c.forward
    assert np.abs(across).max() <= c.sideways + 1e-5 and np.abs(across).max() > 0.9 * c.sideways
    turn = starts[:, 2] - nominal[2]
    assert np.abs(turn).max() <= np.deg2rad(c.heading_deg) + 1e-6


def test_cli_writes_control_outcomes_and_figures(tiny, tmp_path):
    path, cfg, _ = tiny
    out = tmp_path / "out"
    assert sweep.main(["sonar", "--config", str(path), "--out", str(out)]) == 0
    summary = json.loads((out / "control.json").read_text())
    assert len(summary["per_seed"]) == 2 and summary["network"] == {"horizon": 4, "hidden": 5}
    for s in summary["per_seed"]:
        for method in ("replay", "predictive"):
            assert 0 <= s[f"{method}_arrivals"] <= 3
            assert 0 <= s[f"{method}_first_corner_missed"] <= 3
    # Replay does not use the network: one set of runs, counted once in the totals.
    first, second = summary["per_seed"]
    for what in ("arrivals", "collisions", "runs_with_collisions", "first_corner_missed"):
        assert first[f"replay_{what}"] == second[f"replay_{what}"]
        assert summary["totals"][f"replay_{what}"] == first[f"replay_{what}"]
        assert summary["totals"][f"predictive_{what}"] == (
            first[f"predictive_{what}"] + second[f"predictive_{what}"]
        )
    with np.load(out / "control.npz") as f:
        assert f["predictive_poses"].shape == (2, 3, 60, 3)
        # No step ends inside a wall.
        poses = f["predictive_poses"].reshape(-1, 3)
        clearance = jax.vmap(lambda p: sonar.wall_distances(p[:2], jnp.asarray(f["walls"])).min())(
            jnp.asarray(poses)
        )
        assert float(clearance.min()) >= 0.3 - 1e-4
    for name in ("training_curves", "map", "abstraction", "per_step", "control"):
        assert (out / "figures" / f"{name}.png").is_file()
    # What the ablation summary compares, seed by seed, is control.json's.
    network, outcomes = sonar_sweep.outcomes(out)
    assert network == summary["network"] and set(outcomes) == set(sonar_sweep.OUTCOMES)
    for k, values in outcomes.items():
        assert list(values) == [s[k] for s in summary["per_seed"]], k
    # Without --force a second run refuses to touch these results.
    assert sweep.main(["sonar", "--config", str(path), "--out", str(out)]) == 2


def test_a_log_too_short_for_the_teacher_drive_is_refused(tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(TINY_SONAR + "[robot]\nmax_log_len = 150\n")
    assert sweep.main(["sonar", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "robot.max_log_len (150) is too short for the teacher's drive" in err, err
    assert not (tmp_path / "o").exists()


def test_a_horizon_longer_than_a_teacher_drive_is_refused(tmp_path, capsys):
    path = tmp_path / "long.toml"
    path.write_text(TINY_SONAR.replace("horizons = [1, 4]", "horizons = [1, 5000]"))
    assert sweep.main(["sonar", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "a horizon of 5000 needs teacher drives longer than that" in err, err
    assert not (tmp_path / "o").exists()


def test_lookahead_longer_than_every_horizon_is_refused(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(TINY_SONAR.replace("lookahead = 4", "lookahead = 9"))
    assert sweep.main(["sonar", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "control.lookahead (9) exceeds the longest horizon (4)" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_the_floor_plan_is_the_one_the_drives_and_the_control_see(tiny, tmp_path, capsys):
    _, cfg, plan = tiny
    distinct = dataclasses.replace(cfg, world=sonar_sweep.WorldSection(floor_plan="distinct"))
    np.testing.assert_array_equal(sonar_sweep.walls(distinct), hospital.walls("distinct"))
    drives, regular = sonar_sweep.drive_routes(distinct), sonar_sweep.drive_routes(cfg)
    # The same teacher commands at first; the readings differ once the wider corridor
    # comes into range near the first corner.
    readings = (drives["training_readings"], regular["training_readings"])
    assert np.array_equal(readings[0][:50], readings[1][:50])
    assert not np.array_equal(readings[0], readings[1])
    path = tmp_path / "bad.toml"
    path.write_text(TINY_SONAR + "[world]\nfloor_plan = 'round'\n")
    assert sweep.main(["sonar", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "world.floor_plan must be one of regular, distinct, got 'round'" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "o").exists()


def test_keys_come_from_configuration_and_seed(tiny):
    """A network's initial weights come from `fold_in(fold_in(root, config_id), seed)`
    (docs/running.md, *How a sweep becomes one program*), so other (configuration, seed) pairs start
    from other weights."""
    _, cfg, plan = tiny
    spec = plan.groups[1].static

    def weights(config_id, seed):
        return sonar_sweep.init(spec, {"config_id": config_id, "seed": seed}, plan.data)["params"]

    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(cfg.sweep.root_seed), 1), 1)
    expected = elman.init_params(jax.random.fold_in(key, 0), spec.n_in, spec.hidden, spec.horizon)
    for name, value in weights(1, 1).items():
        np.testing.assert_array_equal(value, expected[name])
    for other in ((1, 0), (0, 1)):
        assert not np.array_equal(weights(*other)["w_in"], expected["w_in"])
