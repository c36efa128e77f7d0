"""Predictive control (protocol §1, §3, §4): the grid-world attempt against a plain
step-by-step reference, the lookahead rule against its formula, and the rollout against
the environment's own steps."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc.algorithms import control
from jaxloc.envs import grid_world as gw
from jaxloc.envs import sonar
from jaxloc.models import elman
from jaxloc.tasks import grid_path, sonar_route

GP = gw.GridWorldParams()


def reached_index(path, pos, progress="band"):
    """The path index a robot at `pos` has reached, by searching the whole path: the
    largest within one cell (Chebyshev) of it, or with "on_path" at its cell; -1 if none."""
    if progress == "band":
        hits = np.flatnonzero(np.max(np.abs(path - np.asarray(pos)), axis=1) <= 1)
    else:
        hits = np.flatnonzero(np.all(path == np.asarray(pos), axis=1))
    return int(hits.max()) if hits.size else -1


def searched_tables(path, size, progress):
    """`grid_path.path_tables` by searching the whole path from every cell."""
    index_at = np.full((size, size), -1)
    near = np.zeros((size, size), bool)
    for r in range(size):
        for c in range(size):
            index_at[r, c] = reached_index(path, (r, c), progress)
            near[r, c] = np.any(np.max(np.abs(path - (r, c)), axis=1) <= 1)
    return index_at, near


@pytest.mark.parametrize("progress", ["band", "on_path"])
@pytest.mark.parametrize("name", ["original", "overlapping", "edges"])
def test_path_tables_match_a_search_of_the_path(name, progress):
    # "edges" runs along the border and comes back on itself (a cell visited twice).
    path = (
        gw.path_from_runs(((gw.UP, 1), (gw.RIGHT, 31), (gw.DOWN, 31), (gw.UP, 2)))
        if name == "edges"
        else gw.make_paths(GP)[name]
    )
    index_at, near = grid_path.path_tables(jnp.asarray(path), GP.size, progress)
    want_index, want_near = searched_tables(path, GP.size, progress)
    np.testing.assert_array_equal(index_at, want_index)
    np.testing.assert_array_equal(near, want_near)


def tracked(path, positions, progress):
    """`grid_path.band_tracker` along `positions`, from the path's first cell."""
    track = grid_path.band_tracker(jnp.asarray(path), 8, progress)
    following, distance = track(jnp.bool_(True), jnp.int32(0), jnp.asarray(path[0]))
    for pos in positions:
        following, distance = track(following, distance, jnp.asarray(pos))
    return bool(following), int(distance)


def band_loop(path, positions, progress):
    """The thesis' rule, one step at a time: progress counts while the robot has never
    been more than one cell from the path."""
    following, distance = True, 0
    for pos in [path[0], *positions]:
        following = following and reached_index(path, pos, "band") >= 0
        if following:
            distance = max(distance, reached_index(path, pos, progress))
    return following, distance


def test_a_robot_beside_the_last_cell_completes_and_one_that_leaves_the_band_does_not():
    # A toy path: right along row 1, then down column 5 to (5, 5), the last cell (index 8).
    path = np.array([(1, c) for c in range(1, 6)] + [(r, 5) for r in range(2, 6)])
    last = len(path) - 1
    beside = [(2, 2), (2, 3), (2, 4), (3, 4), (4, 4), (5, 4)]  # one cell inside the turn
    strays = [(2, 2), (3, 2), (3, 3), (4, 4), (5, 4)]  # (3, 2) is two cells off the path
    on_path = [tuple(p) for p in path[1:]]
    for progress in ("band", "on_path"):
        for positions in (beside, strays, on_path):
            want = band_loop(path, positions, progress)
            assert tracked(path, positions, progress) == want, (progress, positions)
    assert tracked(path, beside, "band") == (True, last)  # completed, though never on it
    assert tracked(path, beside, "on_path") == (True, 0)  # the old rule: never on the path
    assert tracked(path, strays, "band") == (False, 2)  # left the band at (3, 2)
    assert tracked(path, on_path, "on_path") == (True, last)


def reference_attempt(key, params, world, path, lookahead, max_steps):
    """The attempt as its docstring says, one step at a time: split the key in three,
    sense, predict, sum the commands predicted for the next step, move while alive.
    Returns `(distance, log rows, cells)`: what was sensed and the command executed from
    each cell, the last row (where it ended) with no command."""
    last = len(path) - 1
    pos, h = path[0], jnp.zeros_like(params["b_hidden"])
    pending = jnp.zeros((lookahead, gw.N_ACTIONS))
    action, best = int(gw.direction(path[0], path[1])), 0
    rows, cells = [], []
    for step in range(max_steps + 1):
        key, key_sense, key_move = jax.random.split(key, 3)
        best = max(best, reached_index(path, pos, GP.progress))
        near = reached_index(path, pos) >= 0
        r = gw.sense(key_sense, world, pos, GP)
        h, out = elman.forward(params, jnp.concatenate([r, jax.nn.one_hot(action, 4)]), h)
        pending = control.shift_and_add(pending, out[:lookahead, gw.N_SENSORS :])
        next_action = int(jnp.argmax(pending[0]))
        cells.append(np.asarray(pos))
        if not (near and best < last and step < max_steps):
            rows.append(np.concatenate([r, np.zeros(4)]))
            break
        rows.append(np.concatenate([r, np.eye(4)[action]]))
        pos = gw.move(key_move, pos, action, GP)
        action = next_action
    return best, np.array(rows, np.float32), np.array(cells)


def trained_attempt_network():
    """A world, its original path and a network trained briefly on one log: its attempts
    follow the path for a while and stray at different places."""
    path = gw.make_paths(GP)["original"]
    world = gw.make_world(jax.random.key(0), GP)
    x, length = gw.teacher_log(jax.random.key(4), world, path, GP)
    params = elman.init_params(jax.random.key(1), gw.N_IN, 10, 2)
    params, _, _ = jax.jit(
        lambda p: elman.train_passes(
            p, elman.zeros_like(p), x[None], length[None], 200, lr=0.2, momentum=0.5
        )
    )(params)
    return path, world, params


def test_grid_attempt_matches_the_step_by_step_reference():
    path, world, params = trained_attempt_network()
    attempt = jax.jit(lambda k: grid_path.control_attempt(k, params, world, path, GP, 2, 80))
    distances = []
    for i in range(6):
        key = jax.random.key(10 + i)
        best, completed = attempt(key)
        assert int(best) == reference_attempt(key, params, world, path, 2, 80)[0]
        assert bool(completed) == (int(best) == len(path) - 1)
        distances.append(int(best))
    assert len(set(distances)) >= 3, distances  # attempts that ended in different ways


def test_a_recorded_attempt_logs_what_the_robot_sensed_and_did():
    path, world, params = trained_attempt_network()
    max_steps = 80
    plain = jax.jit(lambda k: grid_path.control_attempt(k, params, world, path, GP, 2, max_steps))
    recorded = jax.jit(
        lambda k: grid_path.control_attempt(k, params, world, path, GP, 2, max_steps, record=True)
    )
    for i in range(3):
        key = jax.random.key(10 + i)
        best, completed, x, length, cells = recorded(key)
        assert (int(best), bool(completed)) == tuple(map(int, plain(key)))  # the same drive
        _, rows, visited = reference_attempt(key, params, world, path, 2, max_steps)
        n = int(length)
        assert n == len(rows) and x.shape == (max_steps + 1, gw.N_IN)
        np.testing.assert_allclose(x[:n], rows, atol=1e-7)
        np.testing.assert_array_equal(cells[:n], visited)
        assert not np.any(x[n:]) and np.all(cells[n:] == -1)
    with pytest.raises(ValueError, match="before_sensing"):
        after = dataclasses.replace(GP, command_chosen="after_sensing")
        grid_path.control_attempt(key, params, world, path, after, 2, max_steps, record=True)


def literal_command_average(P, i, lookahead, commands):
    """protocol §1: the average of the command parts of `P[i, 0], P[i-1, 1], ...,
    P[i-L+1, L-1]` (those that exist), divided by `min(i + 1, L)`."""
    terms = [P[i - k, k, commands] for k in range(lookahead) if i - k >= 0]
    return np.sum(terms, axis=0) / min(i + 1, lookahead)


@pytest.mark.parametrize("lookahead", [1, 4])
def test_running_sums_follow_the_lookahead_formula(lookahead):
    rng = np.random.default_rng(3)
    steps, horizon, n_in = 12, 6, 7
    commands = slice(3, n_in)
    P = rng.uniform(size=(steps, horizon, n_in)).astype(np.float32)
    pending = jnp.zeros((lookahead, n_in - 3))
    for i in range(steps):
        pending = control.shift_and_add(pending, jnp.asarray(P[i, :lookahead, commands]))
        want = literal_command_average(P, i, lookahead, commands)
        np.testing.assert_allclose(pending[0] / min(i + 1, lookahead), want, rtol=1e-6)


def test_sonar_policy_picks_the_command_of_the_lookahead_formula():
    """`predictive_policy` with lookahead 3 on a random 5-step network, against the
    formula applied to the predictions of a plain forward pass over the same inputs."""
    sp = sonar.SonarParams()
    n_sensors, lookahead, steps = 4, 3, 10
    n_in = n_sensors + sonar.N_MOTOR
    params = elman.init_params(jax.random.key(5), n_in, 9, 5)
    # Larger weights than the initial U(-0.1, 0.1), so that the commands differ.
    params = jax.tree.map(lambda w: 30 * w, params)
    params["b_out"] = jax.random.normal(jax.random.key(6), params["b_out"].shape)
    encoder = lambda readings: readings[:n_sensors]  # noqa: E731
    env, env_params, _ = sonar_route.environment(jnp.zeros((1, 4)), jnp.zeros(3), sp)
    make_policy = sonar_route.predictive(params, encoder, lookahead, sonar.FORWARD)
    policy, p_state = make_policy(env, env_params)
    rng = np.random.default_rng(7)
    h, P, chosen, want = jnp.zeros(9), [], [], []
    for i in range(steps):
        readings = jnp.asarray(rng.uniform(size=sonar.N_SONARS), jnp.float32)
        velocity = jnp.asarray(rng.uniform(0, 0.5, size=2), jnp.float32)
        command = jnp.int32(rng.integers(sonar.N_COMMANDS))
        obs = jnp.concatenate([readings, jnp.zeros(2)])
        state = sonar.SonarEnvState(pose=jnp.zeros(3), velocity=velocity, time=jnp.int32(i))
        # The policy executes the command its state carries and carries the next one.
        executed, p_state = policy(p_state[:2] + (command,), i, obs, state)
        assert int(executed) == int(command)
        action = p_state[2]
        x = jnp.concatenate([encoder(readings), sonar.motor_vector(velocity, command, sp)])
        h, out = elman.forward(params, x, h)
        P.append(np.asarray(out).reshape(5, n_in))
        chosen.append(int(action))
        want.append(
            int(
                np.argmax(
                    literal_command_average(
                        np.stack(P), i, lookahead, slice(n_in - sonar.N_COMMANDS, n_in)
                    )
                )
            )
        )
    assert chosen == want
    assert len(set(chosen)) >= 2, chosen  # the commands differ, so the check has teeth


def straight_then(points, heading):
    """Poses along `points` `[n, 2]`, all with `heading` (radians)."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    return np.concatenate([points, np.full((len(points), 1), heading)], axis=1)


@pytest.mark.parametrize("south", [True, False], ids=["right_turn", "left_turn"])
def test_the_first_corner_is_made_gone_straight_past_or_turned_short_of(south):
    """Hand-made drives along a route east then (south or north) from (10, 0): one makes
    the corner, one drives on east, one turns at the corner into the wall, one stops
    before the corner; poses past a drive's steps do not count."""
    sign = -1.0 if south else 1.0
    route = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0 * sign], [12.0, 5.0 * sign]])
    east = [(x, 0.0) for x in range(0, 11)]
    turn = sign * np.pi / 2
    drives = [
        np.concatenate(
            [straight_then(east, 0.0), straight_then([(10, 1 * sign), (10, 2.5 * sign)], turn)]
        ),
        straight_then(east + [(11, 0), (12, 0), (13, 0)], 0.0),
        np.concatenate(
            [straight_then(east[:-1], 0.0), straight_then([(10.3, 0.5 * sign)] * 3, 1.4 * sign)]
        ),
        np.concatenate([straight_then(east[:5], 0.0), straight_then([(4, 0)] * 8, 0.0)]),
    ]
    length = max(len(d) for d in drives)
    steps = np.array([len(d) for d in drives])
    # Padding past each drive's steps sits on the second leg's middle, and is not driven.
    poses = np.stack(
        [
            np.concatenate(
                [d, straight_then([route[1] + [0, 2.5 * sign]] * (length - len(d)), turn)]
            )
            for d in drives
        ]
    )
    out = sonar_route.first_corner(poses, steps, route, 1.0)
    np.testing.assert_array_equal(out["made"], [True, False, False, False])
    np.testing.assert_array_equal(out["went_straight"], [False, True, False, False])
    np.testing.assert_allclose(out["ended"], [d[-1, :2] for d in drives])
