"""benchmarks/envs.py: its NumPy reference agrees with jaxloc's sonar robot, and its quick
mode runs and writes JSON of the expected structure with positive numbers (no timing
thresholds)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
from bench_helpers import load_benchmark, positive

from jaxloc.envs import hospital, sonar

bench = load_benchmark("envs")
WALLS = hospital.walls()


def test_numpy_reference_matches_jaxloc():
    rng = np.random.default_rng(0)
    poses = bench.start_poses(32, rng)
    got = np.asarray(
        jax.vmap(sonar.cast, in_axes=(0, None))(jnp.asarray(poses), jnp.asarray(WALLS))
    )
    expected = np.stack([bench.numpy_cast(p, WALLS) for p in poses])
    np.testing.assert_allclose(got, expected, atol=1e-4)
    # Noise-free dynamics, including collisions: the same poses and velocities.
    params = sonar.SonarParams(velocity_noise=0.0, angular_velocity_noise=0.0, range_noise=0.0)
    targets = np.asarray(sonar.command_targets(params), np.float64)
    pose, velocity = poses[0].astype(np.float64), np.zeros(2)
    state = sonar.SonarState(pose=jnp.asarray(poses[0]), velocity=jnp.zeros(2))
    step = jax.jit(sonar.step)
    hits = 0
    for command in rng.choice(6, 300, p=[0.05, 0.5, 0.1, 0.1, 0.125, 0.125]):
        pose, velocity, readings, collided = bench.numpy_step(
            rng, pose, velocity, command, WALLS, params, targets
        )
        obs, state, jax_collided, _ = step(
            jax.random.key(0), state, jnp.int32(command), jnp.asarray(WALLS), params
        )
        assert bool(jax_collided) == collided
        hits += collided
        np.testing.assert_allclose(np.asarray(state.pose), pose, atol=1e-5)
        np.testing.assert_allclose(np.asarray(obs), readings, atol=1e-4)
        # Carry on from jaxloc's float32 state, so the two never drift apart.
        pose = np.asarray(state.pose, np.float64)
        velocity = np.asarray(state.velocity, np.float64)
    assert hits > 0  # the collision branch was compared too


def test_quick_mode_writes_a_result(tmp_path):
    assert bench.main(["--quick", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "envs.json").read_text())
    assert (tmp_path / "envs.md").read_text().count("|") > 10
    assert result["settings"]["quick"] is True
    for key in ("cpu", "cores", "jax", "devices", "date", "git_commit"):
        assert result["machine"][key], key
    batches = result["settings"]["batch_sizes"]
    for name in ("grid_world", "sonar"):
        assert [row["batch"] for row in result[name]] == batches
        for row in result[name]:
            for key in ("compile_seconds", "steps_per_second", "steps_per_second_median"):
                assert positive(row[key]), (name, key)
            assert row["run_seconds"] and all(positive(t) for t in row["run_seconds"])
    assert positive(result["numpy_reference"]["steps_per_second"])
    assert positive(result["ratio_at_numpy_batch"])
    assert result["max_abs_range_difference_vs_numpy"] < 1e-4
