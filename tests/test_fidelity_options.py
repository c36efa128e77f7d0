"""The protocol options that the fidelity ablations vary: when the grid world's command is
chosen (against a hand-written loop), the sigmoid-derivative offset (against `jax.grad`
through a sigmoid with that derivative) and the biases' initialisation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc.envs import grid_world as gw
from jaxloc.experiments import common, sonar
from jaxloc.experiments import grid_world as grid_sweep
from jaxloc.models import elman
from jaxloc.runtime import config
from jaxloc.runtime.config import ConfigError
from jaxloc.tasks import grid_path

BEFORE = gw.GridWorldParams()
AFTER = gw.GridWorldParams(command_chosen="after_sensing")


def test_after_sensing_logs_carry_the_command_that_brought_the_robot():
    path = gw.make_paths(BEFORE)["original"]
    world = gw.make_world(jax.random.key(0), BEFORE)
    for seed in range(3):
        key = jax.random.key(seed)
        x_before, n = gw.teacher_log(key, world, path, BEFORE)
        x_after, n_after = gw.teacher_log(key, world, path, AFTER)
        n = int(n)
        assert int(n_after) == n  # the same drive: the draws do not depend on the order
        np.testing.assert_array_equal(x_after[:, :3], x_before[:, :3])
        np.testing.assert_array_equal(x_after[0, 3:], np.zeros(4))
        # Row t carries the command executed from t - 1 (the one row t - 1 carried before).
        np.testing.assert_array_equal(x_after[1:n, 3:], x_before[: n - 1, 3:])
        assert np.all(x_after[n - 1, 3:].sum() == 1)  # the last move, where before had none
        np.testing.assert_array_equal(x_after[n:], 0.0)


def reference_after_sensing(key, params, world, path, max_steps):
    """An after-sensing attempt with lookahead 1, one step at a time: sense, feed the last
    command executed (none at the start), execute the command just predicted (the
    teacher's first)."""
    last = len(path) - 1
    pos, h = path[0], jnp.zeros_like(params["b_hidden"])
    previous, best = None, 0
    for step in range(max_steps + 1):
        key, key_sense, key_move = jax.random.split(key, 3)
        beside = np.flatnonzero(np.max(np.abs(path - np.asarray(pos)), axis=1) <= 1)
        best = max(best, int(beside.max()) if beside.size else -1)  # the band rule
        if not (beside.size and best < last and step < max_steps):
            break
        r = gw.sense(key_sense, world, pos, AFTER)
        command = jnp.zeros(4) if previous is None else jax.nn.one_hot(previous, 4)
        h, out = elman.forward(params, jnp.concatenate([r, command]), h)
        action = int(gw.direction(path[0], path[1])) if step == 0 else int(jnp.argmax(out[0, 3:]))
        pos = gw.move(key_move, pos, action, AFTER)
        previous = action
    return best


def test_after_sensing_attempt_matches_the_step_by_step_reference():
    path = gw.make_paths(AFTER)["original"]
    world = gw.make_world(jax.random.key(0), AFTER)
    x, length = gw.teacher_log(jax.random.key(4), world, path, AFTER)
    params = elman.init_params(jax.random.key(1), gw.N_IN, 10, 2)
    params, _, _ = jax.jit(
        lambda p: elman.train_passes(
            p, elman.zeros_like(p), x[None], length[None], 200, lr=0.2, momentum=0.5
        )
    )(params)
    attempt = jax.jit(lambda k: grid_path.control_attempt(k, params, world, path, AFTER, 1, 60))
    distances = []
    for i in range(5):
        key = jax.random.key(20 + i)
        best, _ = attempt(key)
        assert int(best) == reference_after_sensing(key, params, world, path, 60)
        distances.append(int(best))
    assert max(distances) > 3  # the network drives a part of the path, not only a step


def sigmoid_with_offset(offset):
    """A sigmoid whose derivative is `s (1 - s) + offset`: `jax.grad` of a loss through it
    is the rule that the toolkits with a derivative offset apply."""

    @jax.custom_jvp
    def sigmoid(a):
        return jax.nn.sigmoid(a)

    @sigmoid.defjvp
    def jvp(primals, tangents):
        s = jax.nn.sigmoid(primals[0])
        return s, (s * (1 - s) + offset) * tangents[0]

    return sigmoid


@pytest.mark.parametrize("offset", [0.0, 0.1])
def test_derivative_offset_is_the_gradient_through_the_offset_sigmoid(offset):
    n_in, n_hidden, horizon = 4, 6, 3
    key_p, key_x, key_h, key_t = jax.random.split(jax.random.key(2), 4)
    params = elman.init_params(key_p, n_in, n_hidden, horizon, "uniform")
    x_t = jax.random.uniform(key_x, (n_in,))
    h_prev = jax.random.uniform(key_h, (n_hidden,))
    target = jax.random.uniform(key_t, (horizon, n_in))
    mask = jnp.array([1.0, 1.0, 0.0])  # the last prediction has no target
    sigmoid = sigmoid_with_offset(offset)

    def loss(p):
        hidden = sigmoid(x_t @ p["w_in"] + h_prev @ p["w_ctx"] + p["b_hidden"])
        out = sigmoid(hidden @ p["w_out"] + p["b_out"]).reshape(horizon, n_in)
        return 0.5 * jnp.sum(mask[:, None] * (out - target) ** 2)

    grads, _, value = elman.step_gradient(
        params, x_t, h_prev, target, mask, jnp.ones(n_hidden), derivative_offset=offset
    )
    want = jax.grad(loss)(params)
    np.testing.assert_allclose(value, loss(params), rtol=1e-6)
    for name in params:
        np.testing.assert_allclose(grads[name], want[name], rtol=1e-5, atol=1e-7)


def test_derivative_offset_leaves_switched_off_units_off():
    params = elman.init_params(jax.random.key(3), 4, 6, 2)
    x = jax.random.uniform(jax.random.key(4), (12, 4))
    velocity = elman.zeros_like(params)
    trained, _, _ = elman.masked_train_pass(
        params, velocity, x, 12, lr=0.5, active_hidden=4, derivative_offset=0.1
    )
    plain, _, _ = elman.masked_train_pass(params, velocity, x, 12, lr=0.5, active_hidden=4)
    # The two units switched off keep their input weights: no delta reaches them.
    np.testing.assert_array_equal(trained["w_in"][:, 4:], params["w_in"][:, 4:])
    assert not np.allclose(trained["w_out"], plain["w_out"])  # the offset changes the rest


def test_uniform_biases_leave_the_weights_as_they_are():
    key = jax.random.key(5)
    zero = elman.init_params(key, 7, 20, 10)
    uniform = elman.init_params(key, 7, 20, 10, bias_init="uniform")
    for name in ("w_in", "w_ctx", "w_out"):
        np.testing.assert_array_equal(uniform[name], zero[name])
    for name in ("b_hidden", "b_out"):
        assert np.all(zero[name] == 0)
        assert np.all(np.abs(uniform[name]) <= 0.1) and np.std(uniform[name]) > 0.03
    with pytest.raises(ValueError, match="bias_init"):
        elman.init_params(key, 7, 20, 10, bias_init="normal")


def test_the_options_are_checked():
    cfg = grid_sweep.Config()
    bad = [
        dict(world=grid_sweep.WorldSection(command_chosen="sometimes")),
        dict(training=common.TrainingSection(derivative_offset=-0.1)),
        dict(training=common.TrainingSection(bias_init="normal")),
    ]
    for change in bad:
        with pytest.raises(ConfigError):
            grid_sweep.validate(dataclasses.replace(cfg, **change))
    with pytest.raises(ConfigError, match="not supported by the sonar sweep"):
        sonar.validate(sonar.Config(training=common.TrainingSection(derivative_offset=0.1)))


def test_an_older_run_without_the_new_keys_matches_the_defaults():
    cfg = grid_sweep.Config()
    saved = config.as_saved(cfg)
    del saved["training"]["derivative_offset"], saved["world"]["command_chosen"]
    assert config.matches(saved, cfg)
    saved["training"]["lr"] = 0.5
    assert not config.matches(saved, cfg)
    assert not config.matches(["not", "a", "table"], cfg)


def test_to_toml_reads_back():
    import tomllib

    table = config.as_saved(grid_sweep.Config())
    table["world"]["command_chosen"] = 'after "sensing"'
    assert tomllib.loads(config.to_toml(table)) == table


def test_the_training_route_is_driven_forward_only():
    from jaxloc.envs import hospital
    from jaxloc.envs import sonar as sonar_env

    forward = {sonar_env.FORWARD, sonar_env.FORWARD_LEFT, sonar_env.FORWARD_RIGHT}
    route = jnp.asarray(hospital.routes()["training"])
    walls = jnp.asarray(hospital.walls())
    drive = jax.jit(
        jax.vmap(
            lambda k: sonar_env.teacher_log(
                k, route, walls, sonar_env.SonarParams(), forward_only=True
            )
        )
    )
    _, motor, poses, collisions, length = jax.tree.map(
        np.asarray, drive(jax.random.split(jax.random.key(8), 4))
    )
    for log, n in enumerate(length):
        commands = motor[log, :n, 2:].argmax(1)
        assert set(commands.tolist()) <= forward  # never STOP, never a turn in place
        assert not collisions[log].any()
        assert np.linalg.norm(poses[log, n - 1, :2] - np.asarray(route[-1])) < 0.5
    # The sweep's own training drive is that one; the other routes may turn in place.
    data = sonar.drive_routes(sonar.Config())
    n = int(data["training_len"])
    assert set(data["training_motor"][:n, 2:].argmax(1).tolist()) <= forward


def test_equalized_worlds_cover_the_range_evenly_in_the_same_order():
    key = jax.random.key(9)
    stretched = np.asarray(gw.make_world(key, gw.GridWorldParams(contrast="stretch")))
    stretched = stretched.reshape(-1, 3)
    equalized = np.asarray(gw.make_world(key, BEFORE)).reshape(-1, 3)  # the default
    assert BEFORE.contrast == "equalize"
    n = len(equalized)
    for c in range(3):
        # Every rank once: the values are k / (n - 1), k = 0 .. n - 1 ...
        np.testing.assert_allclose(np.sort(equalized[:, c]), np.arange(n) / (n - 1), atol=1e-6)
        # ... in the order of the stretched image's values (no ties in a blurred image).
        np.testing.assert_array_equal(np.argsort(equalized[:, c]), np.argsort(stretched[:, c]))
    with pytest.raises(ValueError, match="contrast"):
        gw.make_world(key, gw.GridWorldParams(contrast="gamma"))


def turns(cells: np.ndarray) -> list[tuple[int, int]]:
    """The changes of command along a path, as (from, to) action pairs."""
    steps = np.diff(cells, axis=0)
    actions = [int(np.flatnonzero((gw.MOVES == s).all(1))[0]) for s in steps]
    return [(a, b) for a, b in zip(actions, actions[1:], strict=False) if a != b]


def test_the_varied_path_makes_seven_different_turns_where_the_spiral_repeats_them():
    spiral = gw.make_paths(BEFORE)
    varied = gw.make_paths(gw.GridWorldParams(original_path="varied_turns"))
    for name in ("overlapping", "different", "cross", "long_down", "comb"):
        np.testing.assert_array_equal(varied[name], spiral[name])  # only the original changes
    np.testing.assert_array_equal(spiral["original"], gw.path_from_runs(gw.PATH_RUNS["original"]))
    for paths, distinct, spacing in ((spiral, 4, 6), (varied, 7, 3)):
        cells = paths["original"]
        assert len(cells) == 150 and len(turns(cells)) == 7
        assert len(set(turns(cells))) == distinct
        assert cells.min() >= 1 and cells.max() <= 30  # inside the border
        # The path never touches itself, and its parallel legs run `spacing` cells apart
        # (the least Chebyshev distance of cells more than 10 steps apart along it).
        gap = np.abs(cells[:, None] - cells[None]).max(-1)
        steps_apart = np.abs(np.arange(150)[:, None] - np.arange(150)[None])
        assert gap[steps_apart > 3].min() == 2 and gap[steps_apart > 10].min() == spacing
        np.testing.assert_array_equal(cells[:42], paths["overlapping"][:42])
        assert not {tuple(c) for c in cells} & {tuple(c) for c in paths["different"][1:]}
    with pytest.raises(ValueError, match="original_path"):
        gw.make_paths(gw.GridWorldParams(original_path="zigzag"))


def test_a_sweep_file_names_the_original_path():
    cfg = config.from_dict(grid_sweep.Config, {"world": {"original_path": "varied_turns"}})
    grid_sweep.validate(cfg)
    assert grid_sweep.world_params(cfg.world).original_path == "varied_turns"
    bad = config.from_dict(grid_sweep.Config, {"world": {"original_path": "zigzag"}})
    with pytest.raises(ConfigError, match="world.original_path must be one of spiral"):
        grid_sweep.validate(bad)
