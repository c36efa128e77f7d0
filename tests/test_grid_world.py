"""Grid world: paths, world image, moves and teacher logs (protocol §3)."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.envs import grid_world as gw

GP = gw.GridWorldParams()


def turns(path):
    steps = np.diff(path, axis=0)
    return int(np.sum(np.any(steps[1:] != steps[:-1], axis=1)))


def test_paths_match_spec():
    paths = gw.make_paths(GP)
    assert len(paths) == 6
    original = paths["original"]
    assert original.shape == (150, 2) and turns(original) == 7
    for name, cells in paths.items():
        assert np.all(np.abs(np.diff(cells, axis=0)).sum(axis=1) == 1), name  # 4-connected
        assert len({tuple(c) for c in cells}) == len(cells), name  # no cell twice
        assert tuple(cells[0]) == gw.START, name
        assert cells.min() >= 0 and cells.max() < GP.size, name
    on_original = {tuple(c) for c in original}
    shared = [tuple(c) in on_original for c in paths["overlapping"]]
    assert all(shared[:42]) and not any(shared[42:])  # follows, then leaves for good
    # "different": only the start is shared; after the first step at least two cells away.
    cheb = np.abs(paths["different"][2:, None, :] - original[None, 2:, :]).max(-1)
    assert cheb.min() >= 2


def test_world_is_smooth_and_stretched():
    world = np.asarray(gw.make_world(jax.random.key(0), GP))
    assert world.shape == (32, 32, 3)
    np.testing.assert_allclose(world.min(axis=(0, 1)), 0.0, atol=1e-6)
    np.testing.assert_allclose(world.max(axis=(0, 1)), 1.0, atol=1e-6)
    neighbour = np.abs(np.diff(world, axis=0)).mean()
    shuffled = np.abs(
        np.diff(np.random.default_rng(0).permutation(world.reshape(-1, 3)), axis=0)
    ).mean()
    assert neighbour < 0.5 * shuffled  # blurred: neighbours are similar


def test_moves_stay_inside_and_fail_at_the_given_rate():
    keys = jax.random.split(jax.random.key(1), 20000)
    corner = jnp.array([0, 0], jnp.int32)
    refused = jax.vmap(lambda k: gw.move(k, corner, gw.UP, GP))(keys)
    assert np.all(np.asarray(refused) == 0)  # moving off the grid is refused
    moved = jax.vmap(lambda k: gw.move(k, jnp.array([5, 5], jnp.int32), gw.RIGHT, GP))(keys)
    success = np.mean(np.asarray(moved)[:, 1] == 6)
    assert abs(success - 0.95) < 0.01


def test_teacher_log_invariants():
    world = gw.make_world(jax.random.key(2), GP)
    path = gw.make_paths(GP)["original"]
    keys = jax.random.split(jax.random.key(3), 400)
    x, length = jax.vmap(lambda k: gw.teacher_log(k, world, path, GP))(keys)
    x, length = np.asarray(x), np.asarray(length)
    assert abs(length.mean() - 150 / 0.95) < 1.0  # 149 moves at 0.95 success, plus the arrival
    assert length.min() >= 150 and length.max() < GP.max_log_len
    for log, n in zip(x[:20], length[:20]):
        commands = log[: n - 1, 3:]
        assert np.all(commands.sum(axis=1) == 1) and np.all((commands == 0) | (commands == 1))
        assert np.all(log[n - 1, 3:] == 0)  # arrival: no command
        assert np.all(log[n:] == 0)  # padding
        assert np.all((log[:n, :3] >= 0) & (log[:n, :3] <= 1))
        # every move the path needs is commanded, repeated only after failures
        needed = np.bincount([gw.direction(a, b) for a, b in zip(path[:-1], path[1:])], minlength=4)
        commanded = np.bincount(commands.argmax(axis=1), minlength=4)
        assert np.all(commanded >= needed) and commanded.sum() - needed.sum() < 40


def test_gymnax_style_reset_and_step():
    world = gw.make_world(jax.random.key(4), GP)
    obs, state = gw.reset(jax.random.key(5), world, GP)
    assert obs.shape == (3,) and tuple(state.pos) == gw.START

    def run(state, key):
        action = jax.random.randint(key, (), 0, 4)
        obs, state, reward, done, _ = gw.step(key, state, action, GP)
        return state, state.pos

    _, positions = jax.lax.scan(jax.jit(run), state, jax.random.split(jax.random.key(6), 3000))
    positions = np.asarray(positions)
    assert positions.min() >= 0 and positions.max() < GP.size
    assert np.all(np.abs(np.diff(positions, axis=0)).sum(axis=1) <= 1)
