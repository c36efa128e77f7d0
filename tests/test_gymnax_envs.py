"""The two worlds as gymnax environments: `grid_world.GridWorld`, `sonar.SonarRobot`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax.environments import environment, spaces
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper, StickyActionWrapper

from jaxloc.envs import grid_world as gw
from jaxloc.envs import hospital
from jaxloc.envs import sonar as so

GRID = gw.GridWorld()
GRID_PARAMS = GRID.default_params
GP = GRID.grid_params(GRID_PARAMS)
SONAR = so.SonarRobot()
SONAR_PARAMS = SONAR.default_params
SP = SONAR_PARAMS.robot

ENVS = {"grid": (GRID, GRID_PARAMS), "sonar": (SONAR, SONAR_PARAMS)}

# Tolerance for floats computed by the same functions in two differently jitted programs.
TOL = {"rtol": 1e-6, "atol": 1e-6}


def step_keys(key):
    """The keys the environments' `step` hands on: gymnax's `Environment.step` splits into
    (step, reset); the modules' `step` splits the step key into (move, sense)."""
    key_step, key_reset = jax.random.split(key)
    key_move, key_sense = jax.random.split(key_step)
    return key_move, key_sense, key_reset


def sonar_obs(readings, velocity):
    return jnp.concatenate([readings, so.motor_vector(velocity, so.STOP, SP)[:2]])


# --------------------------------------------------------------------------------------
# Parameters and spaces
# --------------------------------------------------------------------------------------


def test_grid_default_params_and_spaces():
    assert isinstance(GRID, environment.Environment)
    world = gw.make_world(jax.random.key(0), gw.GridWorldParams())
    np.testing.assert_array_equal(GRID_PARAMS.world, world)
    assert tuple(np.asarray(GRID_PARAMS.start)) == gw.START
    assert GRID_PARAMS.move_prob == 0.95 and GRID_PARAMS.sensor_noise == 0.05
    assert GRID_PARAMS.max_steps_in_episode == 180
    assert GP.size == 32 and GP.move_prob == 0.95 and GP.sensor_noise == 0.05
    other = gw.GridWorld(gw.GridWorldParams(size=8, move_prob=0.5), world_seed=3)
    assert other.default_params.world.shape == (8, 8, 3)
    assert other.default_params.move_prob == 0.5
    np.testing.assert_array_equal(
        other.default_params.world, gw.make_world(jax.random.key(3), other.world_params)
    )
    assert other.grid_params(other.default_params).size == 8
    action_space = GRID.action_space(GRID_PARAMS)
    assert isinstance(action_space, spaces.Discrete) and action_space.n == 4
    assert GRID.num_actions == 4
    box = GRID.observation_space(GRID_PARAMS)
    assert isinstance(box, spaces.Box) and box.shape == (3,)
    assert (box.low, box.high) == (0.0, 1.0)
    assert GRID.name == "GridWorld-jaxloc"
    with pytest.raises(ValueError):
        gw.GridWorld.params_for(np.zeros((4, 5, 3)))
    with pytest.raises(ValueError):
        GRID.get_obs(GRID.reset(jax.random.key(0), GRID_PARAMS)[1], GRID_PARAMS)


def test_sonar_default_params_and_spaces():
    assert isinstance(SONAR, environment.Environment)
    np.testing.assert_array_equal(SONAR_PARAMS.walls, hospital.walls())
    np.testing.assert_array_equal(
        SONAR_PARAMS.start, hospital.start_pose(hospital.routes()["training"])
    )
    assert SP == so.SonarParams() and SONAR_PARAMS.max_steps_in_episode == 600
    slow = so.SonarRobot(so.SonarParams(forward_speed=0.25))
    assert slow.default_params.robot.forward_speed == 0.25
    action_space = SONAR.action_space(SONAR_PARAMS)
    assert isinstance(action_space, spaces.Discrete) and action_space.n == 6
    assert SONAR.num_actions == 6 == so.N_COMMANDS
    box = SONAR.observation_space(SONAR_PARAMS)
    assert isinstance(box, spaces.Box) and box.shape == (18,)
    assert (box.low, box.high) == (0.0, 1.0)
    assert SONAR.name == "SonarRobot-jaxloc"
    with pytest.raises(ValueError):
        so.SonarRobot.params_for(np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ValueError):
        so.SonarRobot.params_for(np.zeros((3, 4)), np.zeros(2))


@pytest.mark.parametrize("name", ENVS)
def test_never_terminates(name):
    env, params = ENVS[name]
    _, state = env.reset(jax.random.key(0), params)
    assert not bool(env.is_terminal(state, params))
    assert not bool(env.is_terminated(state, params))
    assert not bool(env.is_truncated(state, params))
    assert bool(env.is_truncated(state.replace(time=params.max_steps_in_episode), params))


# --------------------------------------------------------------------------------------
# The same dynamics as the module functions
# --------------------------------------------------------------------------------------


def test_grid_reset_is_the_module_reset():
    key = jax.random.key(11)
    obs, state = jax.jit(GRID.reset)(key, GRID_PARAMS)
    obs_ref, ref = jax.jit(lambda k: gw.reset(k, GRID_PARAMS.world, GP))(key)
    np.testing.assert_array_equal(state.pos, ref.pos)
    np.testing.assert_allclose(obs, obs_ref, **TOL)
    assert int(state.time) == 0 and state.pos.dtype == jnp.int32


def test_grid_step_is_the_module_move_and_sense():
    # A cell on the top edge, so UP is refused; a low move_prob so moves also fail.
    params = GRID_PARAMS.replace(move_prob=0.5)
    gp = GRID.grid_params(params)
    state = gw.GridEnvState(pos=jnp.array([0, 5], jnp.int32), time=jnp.int32(4))
    step = jax.jit(GRID.step)
    moved = failed = 0
    for i in range(24):
        key = jax.random.key(100 + i)
        action = i % 4
        obs, new, reward, terminated, truncated, info = step(key, state, action, params)
        key_move, key_sense, _ = step_keys(key)
        pos = gw.move(key_move, state.pos, action, gp)
        np.testing.assert_array_equal(new.pos, pos)
        np.testing.assert_allclose(obs, gw.sense(key_sense, params.world, pos, gp), **TOL)
        np.testing.assert_allclose(obs, info["final_observation"], **TOL)
        assert int(new.time) == 5 and float(reward) == 0.0
        assert not bool(terminated) and not bool(truncated)
        if action == gw.UP:
            np.testing.assert_array_equal(new.pos, state.pos)  # off the grid: refused
        elif np.array_equal(new.pos, state.pos):
            failed += 1
        else:
            np.testing.assert_array_equal(new.pos, state.pos + gw.MOVES[action])
            moved += 1
    assert moved > 0 and failed > 0  # both outcomes of move_prob = 0.5 were checked


def test_grid_params_reach_the_dynamics():
    # No noise: the observation is the colour of the cell; move_prob 0 never moves.
    params = GRID_PARAMS.replace(sensor_noise=0.0, move_prob=0.0)
    obs, state = GRID.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(obs, GRID_PARAMS.world[gw.START])
    for i in range(5):
        obs, state, *_ = GRID.step(jax.random.key(i), state, gw.RIGHT, params)
    np.testing.assert_array_equal(state.pos, gw.START)
    np.testing.assert_array_equal(obs, GRID_PARAMS.world[gw.START])
    params = params.replace(move_prob=1.0, start=jnp.array([4, 7], jnp.int32))
    obs, state = GRID.reset(jax.random.key(0), params)
    obs, state, *_ = GRID.step(jax.random.key(1), state, gw.DOWN, params)
    np.testing.assert_array_equal(state.pos, [5, 7])
    np.testing.assert_array_equal(obs, GRID_PARAMS.world[5, 7])


def test_sonar_reset_is_the_module_reset():
    key = jax.random.key(12)
    obs, state = jax.jit(SONAR.reset)(key, SONAR_PARAMS)
    readings, ref = jax.jit(lambda k: so.reset(k, SONAR_PARAMS.start, SONAR_PARAMS.walls, SP))(key)
    np.testing.assert_array_equal(state.pose, ref.pose)
    np.testing.assert_array_equal(state.velocity, np.zeros(2))
    np.testing.assert_allclose(obs, sonar_obs(readings, ref.velocity), **TOL)
    np.testing.assert_allclose(obs[16:], [0.0, 0.5])  # at rest: v = 0, w = 0
    assert int(state.time) == 0


def test_sonar_step_is_the_module_move_and_sense():
    walls = SONAR_PARAMS.walls
    _, state = SONAR.reset(jax.random.key(0), SONAR_PARAMS)
    # Moving, without turning: every command's target gives another next velocity.
    state = state.replace(velocity=jnp.array([0.3, 0.0], jnp.float32), time=jnp.int32(7))
    step = jax.jit(SONAR.step)
    for command in range(so.N_COMMANDS):
        key = jax.random.key(200 + command)
        obs, new, reward, terminated, truncated, info = step(key, state, command, SONAR_PARAMS)
        key_move, key_sense, _ = step_keys(key)
        robot = so.SonarState(pose=state.pose, velocity=state.velocity)
        ref, collided = so.move(key_move, robot, command, walls, SP)
        np.testing.assert_allclose(new.pose, ref.pose, **TOL)
        np.testing.assert_allclose(new.velocity, ref.velocity, **TOL)
        readings = so.sense(key_sense, ref.pose, walls, SP)
        np.testing.assert_allclose(obs, sonar_obs(readings, ref.velocity), **TOL)
        assert not bool(collided) and not bool(info["collided"])
        assert int(new.time) == 8 and float(reward) == 0.0
        assert not bool(terminated) and not bool(truncated)
        assert not np.allclose(new.pose, state.pose)  # it moved (it was not at rest)
    velocities = [
        np.asarray(step(jax.random.key(5), state, c, SONAR_PARAMS)[1].velocity) for c in range(6)
    ]
    assert len({tuple(np.round(v, 5)) for v in velocities}) == 6


def test_sonar_collision_is_reported_and_does_not_end_the_episode():
    # 0.33 m from the west wall, facing it at 0.5 m/s: the next 5 cm would touch it.
    pose = jnp.array([0.33, 12.5, np.pi], jnp.float32)
    state = so.SonarEnvState(pose=pose, velocity=jnp.array([0.5, 0.0]), time=jnp.int32(3))
    key = jax.random.key(3)
    obs, new, _, terminated, truncated, info = SONAR.step(key, state, so.FORWARD, SONAR_PARAMS)
    key_move, key_sense, _ = step_keys(key)
    robot = so.SonarState(pose=pose, velocity=state.velocity)
    _, collided = so.move(key_move, robot, so.FORWARD, SONAR_PARAMS.walls, SP)
    assert bool(collided) and bool(info["collided"])
    assert not bool(terminated) and not bool(truncated) and int(new.time) == 4
    np.testing.assert_array_equal(new.pose, pose)  # stays where it was, not reset
    np.testing.assert_array_equal(new.velocity, np.zeros(2))
    readings = so.sense(key_sense, pose, SONAR_PARAMS.walls, SP)
    np.testing.assert_allclose(obs, sonar_obs(readings, jnp.zeros(2)), **TOL)


@pytest.mark.parametrize("name", ENVS)
def test_step_at_the_limit_resets_with_the_reset_key(name):
    env, params = ENVS[name]
    _, state = env.reset(jax.random.key(0), params)
    state = state.replace(time=jnp.int32(params.max_steps_in_episode - 1))
    key = jax.random.key(9)
    obs, new, _, terminated, truncated, info = env.step(key, state, 1, params)
    assert bool(truncated) and not bool(terminated)
    _, _, key_reset = step_keys(key)
    obs_reset, state_reset = env.reset_env(key_reset, params)
    np.testing.assert_allclose(obs, obs_reset, **TOL)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(state_reset)):
        np.testing.assert_allclose(a, b, **TOL)
    assert int(new.time) == 0
    obs_last, _, _, _, _ = env.step_env(jax.random.split(key)[0], state, 1, params)
    np.testing.assert_allclose(info["final_observation"], obs_last, **TOL)
    assert not np.allclose(info["final_observation"], obs)


# --------------------------------------------------------------------------------------
# jit, vmap, observation space
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ENVS)
def test_reset_and_step_vmap_over_keys(name):
    env, params = ENVS[name]
    n = 6
    keys = jax.random.split(jax.random.key(21), n)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    obs, state = reset(keys, params)
    box = env.observation_space(params)
    assert obs.shape == (n, *box.shape) and obs.dtype == jnp.float32
    actions = jnp.arange(n) % env.num_actions
    keys2 = jax.random.split(jax.random.key(22), n)
    obs2, state2, reward, terminated, truncated, info = step(keys2, state, actions, params)
    assert obs2.shape == obs.shape and reward.shape == (n,)
    assert len({tuple(np.round(np.asarray(o), 6)) for o in obs}) == n  # noise per key
    for i in range(n):
        o, s = env.reset(keys[i], params)
        np.testing.assert_allclose(obs[i], o, **TOL)
        o, s, r, te, tr, _ = env.step(keys2[i], s, actions[i], params)
        np.testing.assert_allclose(obs2[i], o, **TOL)
        for a, b in zip(jax.tree.leaves(state2), jax.tree.leaves(s)):
            np.testing.assert_allclose(a[i], b, **TOL)
        assert bool(box.contains(obs[i])) and bool(box.contains(obs2[i]))
    assert not np.any(terminated) and not np.any(truncated)
    if name == "sonar":
        assert info["collided"].shape == (n,)


def test_grid_vmap_over_worlds():
    worlds = jnp.stack([gw.make_world(jax.random.key(s), GP) for s in range(3)])
    params = jax.vmap(lambda w: gw.GridWorld.params_for(w, sensor_noise=0.0))(worlds)
    obs, state = jax.vmap(GRID.reset, in_axes=(None, 0))(jax.random.key(0), params)
    np.testing.assert_array_equal(obs, worlds[:, gw.START[0], gw.START[1]])


# --------------------------------------------------------------------------------------
# gymnax wrappers and a jitted rollout
# --------------------------------------------------------------------------------------


def rollout(env, params, key, n_steps):
    """Random actions for `n_steps` steps of a wrapped `env`, jitted and scanned."""
    key_reset, key_run = jax.random.split(key)
    obs, state = env.reset(key_reset, params)

    def body(carry, key_t):
        obs, state = carry
        key_act, key_step = jax.random.split(key_t)
        action = env.action_space(params).sample(key_act)
        obs, state, reward, terminated, truncated, info = env.step(key_step, state, action, params)
        return (obs, state), (obs, state, reward, terminated, truncated, info)

    return jax.lax.scan(body, (obs, state), jax.random.split(key_run, n_steps))[1]


@pytest.mark.parametrize("name", ENVS)
def test_log_wrapper_rollout(name):
    base, params = ENVS[name]
    limit, n_steps, n_envs = 5, 17, 3
    params = params.replace(max_steps_in_episode=limit)
    env = LogWrapper(FlattenObservationWrapper(base))
    run = jax.jit(jax.vmap(lambda k: rollout(env, params, k, n_steps)))
    obs, state, reward, terminated, truncated, info = run(
        jax.random.split(jax.random.key(31), n_envs)
    )
    ends = (np.arange(n_steps) + 1) % limit == 0  # auto-reset at the step limit
    for i in range(n_envs):
        np.testing.assert_array_equal(info["returned_episode"][i], ends)
        np.testing.assert_array_equal(truncated[i], ends)
        valid = np.arange(n_steps) >= limit - 1
        np.testing.assert_array_equal(info["returned_episode_valid"][i], valid)
    assert not np.any(terminated) and np.all(reward == 0.0)
    lengths = np.asarray(info["returned_episode_lengths"])
    assert np.all(lengths[:, ~np.cumsum(ends).astype(bool)] == 0)
    assert np.all(lengths[:, limit - 1 :] == limit)
    assert np.all(info["returned_episode_returns"] == 0.0)
    # Running counters: steps since the last reset.
    running = np.arange(1, n_steps + 1) % limit
    np.testing.assert_array_equal(
        state.episode_lengths, np.broadcast_to(running, (n_envs, n_steps))
    )
    np.testing.assert_array_equal(state.env_state.time, state.episode_lengths)
    # After a reset the robot is back on the start.
    start = params.start
    field = np.asarray(state.env_state.pos if name == "grid" else state.env_state.pose)
    np.testing.assert_allclose(field[:, ends], np.broadcast_to(start, field[:, ends].shape))
    if name == "sonar":
        np.testing.assert_array_equal(np.asarray(state.env_state.velocity)[:, ends], 0.0)
        assert info["collided"].shape == (n_envs, n_steps)
    box = env.observation_space(params)
    assert obs.shape == (n_envs, n_steps, *box.shape)
    assert np.all(obs >= 0.0) and np.all(obs <= 1.0)
    assert bool(jax.vmap(jax.vmap(box.contains))(obs).all())
    # The random actions moved the robots off the start between resets.
    assert not np.allclose(field[:, ~ends], start)


def test_sticky_action_wrapper_on_the_grid():
    # Every action sticks to the one after reset (0, UP): the robot only ever goes up.
    env = StickyActionWrapper(GRID, sticky_action_prob=1.0)
    params = GRID_PARAMS.replace(move_prob=1.0, start=jnp.array([6, 9], jnp.int32))
    _, state, *_ = jax.jit(lambda k: rollout(env, params, k, 10))(jax.random.key(4))
    pos = np.asarray(state.env_state.pos)
    np.testing.assert_array_equal(pos[:, 1], 9)
    np.testing.assert_array_equal(pos[:, 0], np.maximum(5 - np.arange(10), 0))
