"""Property-based checks of the grid world (hypothesis): random starts, actions, params."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxloc.envs import grid_world as gw

SIZE = 32


@jax.jit
def walk(key, start, actions, move_prob):
    params = gw.GridWorldParams(move_prob=move_prob)

    def body(pos, inputs):
        key, action = inputs
        pos = gw.move(key, pos, action, params)
        return pos, pos

    keys = jax.random.split(key, actions.shape[0])
    _, positions = jax.lax.scan(body, start, (keys, actions))
    return positions


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    start=st.tuples(st.integers(0, SIZE - 1), st.integers(0, SIZE - 1)),
    actions=st.lists(st.integers(0, 3), min_size=64, max_size=64),
    move_prob=st.floats(0.0, 1.0),
)
def test_robot_never_leaves_the_grid_and_moves_at_most_one_cell(seed, start, actions, move_prob):
    start = jnp.array(start, jnp.int32)
    positions = np.asarray(walk(jax.random.key(seed), start, jnp.array(actions), move_prob))
    assert positions.min() >= 0 and positions.max() < SIZE
    steps = np.abs(np.diff(np.concatenate([np.asarray(start)[None], positions]), axis=0))
    assert np.all(steps.sum(axis=1) <= 1)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), name=st.sampled_from(sorted(gw.PATH_RUNS)))
def test_every_teacher_log_completes_its_path(seed, name):
    params = gw.GridWorldParams(sensor_noise=0.0)
    world = gw.make_world(jax.random.key(seed), params)
    path = gw.make_paths(params)[name]
    x, length = gw.teacher_log(jax.random.key(seed + 1), world, path, params)
    x, length = np.asarray(x), int(length)
    assert len(path) <= length < params.max_log_len
    # Noise-free: the last recorded colour is the colour of the last path cell.
    np.testing.assert_allclose(x[length - 1, :3], np.asarray(world)[tuple(path[-1])], atol=1e-6)
    assert np.all(x[length - 1, 3:] == 0)
