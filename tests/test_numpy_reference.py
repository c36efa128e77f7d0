"""benchmarks/numpy_reference.py: the plain-NumPy baseline agrees with jaxloc.

The reference is written independently (a Python loop per step, hand-derived backprop), so
agreement checks both sides: the baseline that benchmarks time is the same algorithm.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc.algorithms import metrics
from jaxloc.envs import grid_world
from jaxloc.models import elman

_REFERENCE_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "numpy_reference.py"


def _load_reference():
    spec = importlib.util.spec_from_file_location("numpy_reference", _REFERENCE_PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("numpy_reference", module)
    spec.loader.exec_module(module)
    return module


ref = _load_reference()

N_IN, T_MAX, LENGTH = 5, 14, 10


def padded_log(seed: int) -> np.ndarray:
    """A random log `[T_MAX, N_IN]` in [0, 1]; rows past LENGTH hold garbage (must be ignored)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(size=(T_MAX, N_IN)).astype(np.float32)


def jax_model(n_hidden: int, horizon: int, seed: int = 0):
    """jaxloc-initialised params with nonzero biases (so bias paths are exercised)."""
    params = elman.init_params(jax.random.key(seed), N_IN, n_hidden, horizon)
    params["b_hidden"] = params["b_hidden"] + 0.05
    params["b_out"] = params["b_out"] - 0.05
    return params


def assert_tree_close(got: dict, want: dict, rtol=1e-5, atol=1e-6):
    for k in ref.PARAM_KEYS:
        np.testing.assert_allclose(np.asarray(got[k]), want[k], rtol=rtol, atol=atol, err_msg=k)


@pytest.mark.parametrize("horizon", [1, 3])
def test_train_pass_matches_jaxloc_over_passes(horizon):
    x = padded_log(1)
    params = jax_model(6, horizon)
    velocity = jax.tree.map(lambda p: 0.01 * jnp.ones_like(p), params)  # carried momentum
    ref_p, ref_v = ref.as_dtype(params, np.float64), ref.as_dtype(velocity, np.float64)
    lr, momentum = 0.1, 0.5
    for _ in range(3):  # velocity carried from pass to pass on both sides
        params, velocity, loss = elman.train_pass(
            params, velocity, jnp.asarray(x), LENGTH, lr=lr, momentum=momentum
        )
        ref_p, ref_v, ref_loss = ref.train_pass(
            ref_p, ref_v, x, LENGTH, lr, momentum, dtype=np.float64
        )
        assert_tree_close(params, ref_p)
        assert_tree_close(velocity, ref_v)
        np.testing.assert_allclose(float(loss), ref_loss, rtol=1e-5)
    # Not vacuous: training moved the weights well beyond the tolerance.
    start = ref.as_dtype(jax_model(6, horizon), np.float64)
    assert np.max(np.abs(ref_p["w_out"] - start["w_out"])) > 1e-2


def test_train_pass_ignores_padding_and_honours_dtype():
    x = padded_log(2)
    params = ref.init_params(np.random.default_rng(0), N_IN, 4, 2, np.float32)
    velocity = {k: np.zeros_like(v) for k, v in params.items()}
    p_a, v_a, loss_a = ref.train_pass(params, velocity, x, LENGTH, 0.1, 0.5, np.float32)
    x_zero_pad = x.copy()
    x_zero_pad[LENGTH:] = 0.0
    p_b, _, loss_b = ref.train_pass(params, velocity, x_zero_pad, LENGTH, 0.1, 0.5, np.float32)
    for k in ref.PARAM_KEYS:
        assert p_a[k].dtype == np.float32 and v_a[k].dtype == np.float32
        np.testing.assert_array_equal(p_a[k], p_b[k])
        assert not np.array_equal(p_a[k], params[k])  # inputs untouched, outputs trained
    assert loss_a == loss_b > 0.0
    # A log with a single step has no target: nothing trains.
    p_c, v_c, loss_c = ref.train_pass(params, velocity, x, 1, 0.1, 0.5, np.float32)
    assert loss_c == 0.0
    assert_tree_close(p_c, params, rtol=0, atol=0)
    assert_tree_close(v_c, velocity, rtol=0, atol=0)


@pytest.mark.parametrize("horizon", [1, 3, 10])
def test_predict_log_and_errors_match_jaxloc(horizon):
    x = padded_log(3)
    params = jax_model(7, horizon, seed=4)
    preds, hidden = elman.predict_log(params, jnp.asarray(x), LENGTH)
    ref_preds, ref_hidden = ref.predict_log(params, x, LENGTH, dtype=np.float64)
    np.testing.assert_allclose(np.asarray(preds), ref_preds, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(hidden), ref_hidden, rtol=1e-5, atol=1e-6)
    assert not ref_preds[LENGTH:].any() and not ref_hidden[LENGTH:].any()

    # The metrics on the same predictions, with nonzero garbage past LENGTH in both.
    p = np.random.default_rng(5).uniform(size=(T_MAX, horizon, N_IN)).astype(np.float32)
    p[:LENGTH] = np.asarray(preds[:LENGTH])
    x64, p64 = x.astype(np.float64), p.astype(np.float64)
    for jax_fn, ref_fn in [
        (metrics.offline_prediction_error, ref.offline_prediction_error),
        (metrics.online_prediction_error, ref.online_prediction_error),
    ]:
        want = ref_fn(p64, x64, LENGTH)
        assert want[1:LENGTH].min() > 0.0 and not want[LENGTH:].any()
        np.testing.assert_allclose(
            np.asarray(jax_fn(jnp.asarray(p), jnp.asarray(x), LENGTH)), want, rtol=1e-5, atol=1e-7
        )


# --------------------------------------------------------------------------------------
# Grid world teacher
# --------------------------------------------------------------------------------------


def test_constants_match_jaxloc():
    np.testing.assert_array_equal(ref.MOVES, grid_world.MOVES)
    assert ref.ORIGINAL_RUNS == grid_world.PATH_RUNS["original"]
    assert ref.START == grid_world.START and ref.N_IN == grid_world.N_IN
    paths = grid_world.make_paths(grid_world.GridWorldParams())
    np.testing.assert_array_equal(ref.path_from_runs(ref.ORIGINAL_RUNS), paths["original"])


def check_teacher_log(
    x: np.ndarray, length: int, world: np.ndarray, path: np.ndarray, noiseless: bool
):
    """Shared properties of a teacher log from either implementation."""
    n_sens = ref.N_SENSORS
    assert len(path) <= length <= x.shape[0]
    assert not x[length:].any()
    assert x.min() >= 0.0 and x.max() <= 1.0
    commands = x[:length, n_sens:]
    np.testing.assert_array_equal(commands[:-1].sum(axis=1), 1.0)  # one-hot ...
    assert set(np.unique(commands[:-1])) <= {0.0, 1.0}
    assert not commands[-1].any()  # ... except the arrival step
    if not noiseless:
        return
    # Without sensor noise each sensor row is the colour of the robot's cell: recover the
    # path index of every step and check the walk stays on the path, in order.
    colours = world[path[:, 0], path[:, 1]]  # [N, 3]
    dist = np.abs(x[:length, None, :n_sens] - colours[None]).max(axis=-1)
    index = dist.argmin(axis=1)
    np.testing.assert_allclose(dist.min(axis=1), 0.0, atol=1e-6)  # on a path cell
    assert index[0] == 0 and index[-1] == len(path) - 1
    assert set(np.diff(index)) <= {0, 1}
    for t in range(length - 1):  # the command points at the next path cell
        wanted = ref.direction(path[index[t]], path[index[t] + 1])
        assert commands[t].argmax() == wanted


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_reference_teacher_walk(noise):
    rng = np.random.default_rng(7)
    world = ref.make_world(rng)
    assert world.shape == (32, 32, 3) and world.min() == 0.0 and world.max() == 1.0
    path = ref.path_from_runs(ref.ORIGINAL_RUNS)
    x, length = ref.teacher_walk(world, path, rng, sensor_noise=noise, max_log_len=200)
    check_teacher_log(x, length, world, path, noiseless=noise == 0.0)
    assert length > len(path)  # ~150/0.95 steps: some moves failed
    # Moves that always succeed: exactly one step per path cell.
    _, exact = ref.teacher_walk(world, path, rng, move_prob=1.0, sensor_noise=noise)
    assert exact == len(path)


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_jaxloc_teacher_log_has_the_same_properties(noise):
    params = grid_world.GridWorldParams(sensor_noise=noise)
    path = grid_world.make_paths(params)["original"]
    world = grid_world.make_world(jax.random.key(0), params)
    x, length = grid_world.teacher_log(jax.random.key(1), world, path, params)
    check_teacher_log(np.asarray(x), int(length), np.asarray(world), path, noiseless=noise == 0.0)


def test_time_train_step_reports_a_duration():
    seconds = ref.time_train_step(n_hidden=4, horizon=1, dtype=np.float32, passes=1)
    assert np.isfinite(seconds) and seconds > 0.0
