"""The route-following task of the sonar robot (`jaxloc.tasks.sonar_follow.SonarFollow`):
its error is protocol §1's online error of the teacher's drive, its reward and ending are
the thresholds', its reports follow the route's marks, and it runs under jit, vmap and
gymnax's wrappers."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax.wrappers.purerl import LogWrapper

from jaxloc.algorithms import metrics
from jaxloc.envs import hospital, sonar
from jaxloc.models import autoencoder, elman
from jaxloc.tasks.anticipation import Thresholds, thresholded_reward
from jaxloc.tasks.sonar_follow import SonarFollow, route_marks

ENV = SonarFollow()
QUIET = sonar.SonarParams(velocity_noise=0.0, angular_velocity_noise=0.0, range_noise=0.0)
WALLS = jnp.asarray(hospital.walls())
ROUTE = jnp.asarray(hospital.routes()["training"])
START = sonar.route_start(ROUTE)
N_CODE = 4
CODER = autoencoder.init_params(jax.random.key(0), sonar.N_SONARS, N_CODE)
NET = elman.init_params(jax.random.key(1), N_CODE + sonar.N_MOTOR, 6, 3)


def params(net=NET, starts=START, **fields):
    return ENV.params_for(WALLS, starts, CODER, net, route_marks(ROUTE), robot=QUIET, **fields)


@functools.partial(jax.jit, static_argnums=0)
def rollout(env, env_params, actions):
    """Step `env` through `actions [T]`: the observations before each step and the
    per-step rewards, terminated, truncated and info."""
    obs, state = env.reset(jax.random.key(4), env_params)

    def body(carry, inputs):
        obs, state = carry
        k, a = inputs
        new_obs, state, reward, term, trunc, info = env.step(k, state, a, env_params)
        return (new_obs, state), (obs, reward, term, trunc, info)

    keys = jax.random.split(jax.random.key(5), actions.shape[0])
    return jax.lax.scan(body, (obs, state), (keys, actions))[1]


def test_route_marks():
    want = [[13.1, 9.1], [14.4, 5.7], [15.7, 5.7]]
    np.testing.assert_allclose(route_marks(hospital.routes()["training"]), want, rtol=1e-6)


@pytest.fixture(scope="module")
def teacher():
    readings, motor, poses, _, length = sonar.teacher_log(jax.random.key(2), ROUTE, WALLS, QUIET)
    return readings, motor, poses, int(length)


def test_the_teachers_commands_give_its_drive_and_its_online_errors(teacher):
    """Without noise, stepping the teacher's commands from the route's start repeats its
    drive: the observation is `(r_t, c_{t-1}, h_{t-1})` of `elman.predict_log` on the
    coded log, the error `metrics.online_prediction_error`, and the drive passes every
    mark in order, each where the teacher's pose first comes within the radius."""
    readings, motor, poses, length = teacher
    x = jnp.concatenate([jax.vmap(lambda r: autoencoder.encode(CODER, r))(readings), motor], 1)
    x = jnp.where(jnp.arange(x.shape[0])[:, None] < length, x, 0.0)
    actions = jnp.argmax(motor[:length, 2:], axis=-1)
    no_end = Thresholds(end_above=1e9)
    obs, reward, term, trunc, info = rollout(ENV, params(thresholds=no_end), actions)

    preds, hidden = elman.predict_log(NET, x, length)
    want = metrics.online_prediction_error(preds, x, length)[:length]
    np.testing.assert_allclose(info["error"], want, rtol=1e-4, atol=1e-6)
    n_in = N_CODE + sonar.N_MOTOR
    np.testing.assert_allclose(obs[:, :N_CODE], x[:length, :N_CODE], atol=1e-5)
    np.testing.assert_allclose(obs[1:, N_CODE:n_in], x[: length - 1, N_CODE:], atol=1e-5)
    np.testing.assert_allclose(obs[1:, n_in:], hidden[: length - 1], rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(obs[0, N_CODE:], 0.0)
    np.testing.assert_allclose(reward, thresholded_reward(info["error"], no_end)[0])

    marks = route_marks(ROUTE)
    after = np.asarray(poses[1:length, :2])  # the pose after each step but the last
    expected, passed = [], 0
    for p in after:
        if passed < len(marks) and np.linalg.norm(p - marks[passed]) < 1.0:
            passed += 1
        expected.append(passed)
    np.testing.assert_array_equal(info["distance"][: length - 1], expected)
    assert expected[-1] == len(marks) and info["completed"][-1] and not info["completed"][0]
    assert not term.any() and not trunc.any() and not info["collided"].any()


def test_the_offline_reward_error_is_the_offline_error_of_the_teachers_drive(teacher):
    """`reward_error="offline"` over the teacher's drive gives
    `metrics.offline_prediction_error` of its coded log (an 80-step network, as the
    sweep's)."""
    readings, motor, _, length = teacher
    x = jnp.concatenate([jax.vmap(lambda r: autoencoder.encode(CODER, r))(readings), motor], 1)
    x = jnp.where(jnp.arange(x.shape[0])[:, None] < length, x, 0.0)
    actions = jnp.argmax(motor[:length, 2:], axis=-1)
    net = elman.init_params(jax.random.key(3), N_CODE + sonar.N_MOTOR, 6, 80)
    env_params = params(net, thresholds=Thresholds(end_above=1e9))
    info = rollout(SonarFollow(reward_error="offline"), env_params, actions)[4]
    preds, _ = elman.predict_log(net, x, length)
    want = metrics.offline_prediction_error(preds, x, length)[:length]
    np.testing.assert_allclose(info["error"], want, rtol=1e-4, atol=1e-6)


def test_errors_above_the_end_threshold_terminate_and_reset():
    """The zero network predicts 0.5 everywhere: its error from the second step on is far
    above protocol §4's end threshold, so each episode ends at its second step."""
    zero = jax.tree.map(jnp.zeros_like, NET)
    obs, reward, term, trunc, info = rollout(
        LogWrapper(ENV), params(zero), jnp.full((6,), sonar.FORWARD)
    )
    assert (info["error"][1::2] > 0.1875).all()
    np.testing.assert_array_equal(term, [0, 1, 0, 1, 0, 1])
    np.testing.assert_allclose(reward, [1, 0, 1, 0, 1, 0])  # protocol §4: no penalty
    np.testing.assert_array_equal(info["returned_episode_lengths"][1::2], 2)
    np.testing.assert_array_equal(obs[2, N_CODE:], 0.0)  # reset: no motor vector, context
    assert not trunc.any()


def test_step_limit_truncates_and_collisions_are_counted():
    # Turning in place at the start never hits a wall; STOP never moves.
    no_end = Thresholds(end_above=1e9)
    *_, trunc, info = rollout(
        ENV, params(thresholds=no_end, max_steps_in_episode=5), jnp.full((10,), sonar.STOP)
    )
    np.testing.assert_array_equal(trunc, np.arange(1, 11) % 5 == 0)
    # Facing the corridor's side wall, the robot drives into it and stays there.
    facing_wall = START.at[2].add(jnp.pi / 2)
    *_, info = rollout(
        ENV, params(starts=facing_wall, thresholds=no_end), jnp.full((80,), sonar.FORWARD)
    )
    assert info["collided"].sum() > 10
    np.testing.assert_array_equal(info["collisions"], np.cumsum(info["collided"]))
    assert int(info["distance"].max()) == 0


def test_starts_are_drawn_from_the_table():
    starts = jnp.stack([START, START.at[0].add(0.5)])
    keys = jax.random.split(jax.random.key(7), 64)
    poses = jax.vmap(lambda k: ENV.reset(k, params(starts=starts))[1].pose)(keys)
    hits = {round(float(x), 3) for x in poses[:, 0]}
    assert hits == {round(float(START[0]), 3), round(float(START[0]) + 0.5, 3)}


def test_vmap_over_agents_with_their_own_networks():
    nets = jax.tree.map(
        lambda *p: jnp.stack(p),
        NET,
        elman.init_params(jax.random.key(9), N_CODE + sonar.N_MOTOR, 6, 3),
    )
    batched = jax.vmap(lambda net: params(net))(nets)
    actions = jnp.full((8,), sonar.FORWARD)
    _, reward, *_, info = jax.vmap(lambda p: rollout(ENV, p, actions))(batched)
    assert reward.shape == (2, 8)
    assert not np.allclose(info["error"][0], info["error"][1])
    one = rollout(ENV, params(), actions)[-1]["error"]
    np.testing.assert_allclose(info["error"][0], one, rtol=1e-6)


def test_the_hidden_layer_can_be_left_out():
    env = SonarFollow(observe_hidden=False)
    p = params()
    obs, _ = env.reset(jax.random.key(0), p)
    assert obs.shape == env.observation_space(p).shape == (N_CODE + sonar.N_MOTOR,)
    assert ENV.observation_space(p).shape == (N_CODE + sonar.N_MOTOR + 6,)


def test_bad_params_are_refused():
    marks = route_marks(ROUTE)
    with pytest.raises(ValueError, match="walls"):
        ENV.params_for(WALLS[:, :3], START, CODER, NET, marks)
    with pytest.raises(ValueError, match="starts"):
        ENV.params_for(WALLS, START[:2], CODER, NET, marks)
    with pytest.raises(ValueError, match="marks"):
        ENV.params_for(WALLS, START, CODER, NET, marks[:0])
    with pytest.raises(ValueError, match="must read 12 values"):
        wrong = elman.init_params(jax.random.key(1), 7, 6, 3)
        ENV.params_for(WALLS, START, CODER, wrong, marks)
    default = ENV.default_params  # a usable task: gymnax clients read it
    obs, state = ENV.reset(jax.random.key(0), default)
    assert obs.shape == ENV.observation_space(default).shape
    ENV.step(jax.random.key(1), state, 0, default)
