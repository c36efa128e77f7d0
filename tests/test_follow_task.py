"""The path-following task (`jaxloc.tasks.follow.GridFollow`): its error is protocol §1's
online error, its reward and ending are `jaxloc.algorithms.rl`'s, and it runs under jit, vmap and
gymnax's wrappers."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from follow_helpers import STRAIGHT_CELLS, straight_params
from gymnax.wrappers.purerl import LogWrapper

from jaxloc.algorithms import metrics, rl
from jaxloc.envs import grid_world as gw
from jaxloc.models import elman
from jaxloc.tasks.anticipation import Thresholds, thresholded_reward
from jaxloc.tasks.follow import GridFollow

ENV = GridFollow()
GP = gw.GridWorldParams(move_prob=1.0, sensor_noise=0.0)
WORLD = gw.make_world(jax.random.key(0), GP)
PATH = gw.make_paths(GP)["original"]


@functools.partial(jax.jit, static_argnums=0)
def rollout(env, params, actions, key=None):
    """Step `env` through `actions [T]`; returns the per-step outputs (rewards,
    terminated, truncated, info) and the observations before each step."""
    obs, state = env.reset(jax.random.key(4), params)

    def body(carry, inputs):
        obs, state = carry
        k, a = inputs
        new_obs, state, reward, term, trunc, info = env.step(k, state, a, params)
        return (new_obs, state), (obs, reward, term, trunc, info)

    keys = jax.random.split(jax.random.key(5) if key is None else key, actions.shape[0])
    return jax.lax.scan(body, (obs, state), (keys, actions))[1]


def test_reward_is_rl_prediction_reward():
    errors = jnp.array([0.0, 0.049, 0.05, 0.12, 0.2, 0.2001, 0.9])
    for th in (Thresholds(), Thresholds(0.03, 0.1875, 1.0, 0.1, 0.0)):
        agent = rl.Agent(**{k: getattr(th, k) for k in th.__dataclass_fields__})
        got, ends = thresholded_reward(errors, th)
        want, want_ends = rl.prediction_reward(errors, agent)
        np.testing.assert_allclose(got, want)
        np.testing.assert_array_equal(ends, want_ends)


def test_errors_are_the_online_errors_of_the_teachers_log():
    """With certain moves and no noise, stepping the teacher's commands gives, step by
    step, `metrics.online_prediction_error` of the teacher's log, and the observation
    is `(r_t, c_{t-1}, h_{t-1})` of `elman.predict_log`."""
    net = elman.init_params(jax.random.key(1), gw.N_IN, 6, 3)
    x, length = gw.teacher_log(jax.random.key(2), WORLD, PATH, GP)
    n = 40
    actions = jnp.argmax(x[:n, gw.N_SENSORS :], axis=-1)
    params = ENV.params_for(
        WORLD, net, PATH, move_prob=1.0, sensor_noise=0.0, thresholds=Thresholds(end_above=1e9)
    )
    obs, _, term, trunc, info = rollout(ENV, params, actions)
    preds, hidden = elman.predict_log(net, x, length)
    want = metrics.online_prediction_error(preds, x, length)[:n]
    np.testing.assert_allclose(info["error"], want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(obs[:, : gw.N_SENSORS], x[:n, : gw.N_SENSORS], atol=1e-6)
    np.testing.assert_allclose(obs[1:, gw.N_SENSORS : gw.N_IN], x[: n - 1, gw.N_SENSORS :])
    np.testing.assert_allclose(obs[1:, gw.N_IN :], hidden[: n - 1], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(obs[0, gw.N_SENSORS :], 0.0)
    assert not term.any() and not trunc.any()
    # One path cell a step; the band rule counts the furthest path cell beside each.
    path = np.asarray(PATH)
    beside = [np.flatnonzero(np.abs(path - path[k]).max(axis=1) <= 1).max() for k in range(n + 1)]
    np.testing.assert_array_equal(info["distance"], np.maximum.accumulate(beside)[1:])
    on_path = rollout(ENV, params.replace(progress="on_path"), actions)[-1]
    np.testing.assert_array_equal(on_path["distance"], np.arange(1, n + 1))


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"observe_hidden": False},
        {"observe_sensed": False},
        {"observe_prediction": True},
    ],
)
def test_demonstrations_are_what_the_task_observes_along_the_teachers_log(options):
    """With certain moves and no noise, the task's observations when its actions are the
    teacher's are the demonstrations of the teacher's log, and their actions the
    teacher's commands; steps past the log's length are not valid."""
    env = GridFollow(**options)
    net = elman.init_params(jax.random.key(1), gw.N_IN, 6, 3)
    x, length = gw.teacher_log(jax.random.key(2), WORLD, PATH, GP)
    n = 40
    actions = jnp.argmax(x[:n, gw.N_SENSORS :], axis=-1)
    params = env.params_for(
        WORLD, net, PATH, move_prob=1.0, sensor_noise=0.0, thresholds=Thresholds(end_above=1e9)
    )
    obs = rollout(env, params, actions)[0]
    demo_obs, demo_action, valid = env.demonstrations(net, x[None], length[None])
    assert demo_obs.shape[-1] == env.observation_space(params).shape[0] == obs.shape[-1]
    np.testing.assert_allclose(demo_obs[0, :n], obs, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(demo_action[0, :n], actions)
    np.testing.assert_array_equal(valid[0], np.arange(x.shape[0]) < length)
    if options.get("observe_prediction"):  # the readout's command, zero at the start
        preds, _ = elman.predict_log(net, x, length)
        np.testing.assert_allclose(
            demo_obs[0, 1:n, -gw.N_ACTIONS :],
            preds[: n - 1, 0, gw.N_SENSORS :],
            rtol=1e-5,
            atol=1e-6,
        )
        np.testing.assert_array_equal(demo_obs[0, 0, -gw.N_ACTIONS :], 0.0)


def test_the_offline_reward_error_is_the_offline_error_of_the_teachers_log():
    """`reward_error="offline"`: stepping the teacher's commands gives, step by step,
    `metrics.offline_prediction_error` of the teacher's log, and the reward thresholds it."""
    net = elman.init_params(jax.random.key(1), gw.N_IN, 6, 3)
    x, length = gw.teacher_log(jax.random.key(2), WORLD, PATH, GP)
    n = 40
    actions = jnp.argmax(x[:n, gw.N_SENSORS :], axis=-1)
    th = Thresholds(good_below=0.3, end_above=1e9)
    params = ENV.params_for(WORLD, net, PATH, move_prob=1.0, sensor_noise=0.0, thresholds=th)
    _, reward, _, _, info = rollout(GridFollow(reward_error="offline"), params, actions)
    preds, _ = elman.predict_log(net, x, length)
    want = metrics.offline_prediction_error(preds, x, length)[:n]
    np.testing.assert_allclose(info["error"], want, rtol=1e-5, atol=1e-6)
    online = metrics.online_prediction_error(preds, x, length)[:n]
    assert want[0] == 0 and not np.allclose(want, online)  # not the default's error
    np.testing.assert_allclose(reward, thresholded_reward(want, th)[0])
    with pytest.raises(ValueError, match="reward_error"):
        GridFollow(reward_error="delayed")


def test_always_right_runs_the_first_straight():
    """rl.py's known episode: certain moves, always RIGHT: the robot runs the original
    path's first straight (29 cells), one cell past it, and stops at the grid's edge."""
    net = elman.init_params(jax.random.key(1), gw.N_IN, 5, 2)
    params = ENV.params_for(WORLD, net, PATH, move_prob=1.0, thresholds=Thresholds(end_above=1e9))
    *_, info = rollout(ENV, params.replace(progress="on_path"), jnp.full((40,), gw.RIGHT))
    assert (int(info["distance"][19]), int(info["moved"][19])) == (20, 20)
    assert (int(info["distance"][39]), int(info["moved"][39])) == (29, 30)
    assert not info["completed"].any()
    # The band rule: one path cell ahead, and past the corner the next leg's first cell.
    *_, info = rollout(ENV, params, jnp.full((40,), gw.RIGHT))
    assert (int(info["distance"][19]), int(info["distance"][39])) == (21, 30)


def test_a_large_error_terminates_at_the_second_step_and_resets():
    """rl.py's zero network: every prediction is 0.5, the command part alone errs by
    4 * 0.25 / 2 > 0.2 from the second step on. gymnax then resets the episode."""
    zero_net = jax.tree.map(jnp.zeros_like, elman.init_params(jax.random.key(1), gw.N_IN, 5, 2))
    params = ENV.params_for(WORLD, zero_net, PATH)
    env = LogWrapper(ENV)
    obs, reward, term, trunc, info = rollout(env, params, jnp.full((6,), gw.DOWN))
    np.testing.assert_array_equal(term, [0, 1, 0, 1, 0, 1])
    # Step 1: the sensed colour's error and the command's, over n = 2.
    want = (jnp.sum((obs[1, : gw.N_SENSORS] - 0.5) ** 2) + 4 * 0.25) / 2
    np.testing.assert_allclose(info["error"][1], want, rtol=1e-6)
    np.testing.assert_allclose(reward, [1, -1, 1, -1, 1, -1])
    np.testing.assert_array_equal(info["returned_episode_lengths"][1::2], 2)
    np.testing.assert_allclose(info["returned_episode_returns"][1::2], 0.0)
    assert not trunc.any()
    np.testing.assert_array_equal(obs[2, gw.N_SENSORS :], 0.0)  # reset: no command, context


def test_step_limit_truncates():
    params = straight_params(max_steps=12)
    _, reward, term, trunc, info = rollout(ENV, params, jnp.full((24,), gw.RIGHT))
    np.testing.assert_array_equal(trunc, np.arange(1, 25) % 12 == 0)
    assert not term.any() and np.all(reward == 1.0)
    assert info["completed"][11] and info["distance"][11] == STRAIGHT_CELLS


def test_vmap_over_agents_with_their_own_worlds_and_networks():
    """Two agents, each its own world and network, in one jitted, vmapped program, under
    LogWrapper: each gets what it gets alone."""
    nets = [elman.init_params(jax.random.key(i), gw.N_IN, 4, 3) for i in (1, 2)]
    worlds = [WORLD, gw.make_world(jax.random.key(9), GP)]
    each = [ENV.params_for(w, n, PATH) for w, n in zip(worlds, nets)]
    batch = jax.tree.map(lambda *leaves: jnp.stack(leaves), *each)
    env = LogWrapper(ENV)
    actions = jax.random.randint(jax.random.key(3), (20,), 0, 4)
    together = jax.vmap(lambda p: rollout(env, p, actions))(batch)
    for i, params in enumerate(each):
        alone = rollout(env, params, actions)
        for got, want in zip(jax.tree.leaves(together), jax.tree.leaves(alone)):
            np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-6)
    space = ENV.observation_space(each[0])
    assert space.shape == (gw.N_IN + 4,) and space.contains(together[0][0, 3])
    assert ENV.action_space().n == 4


def test_the_hidden_layer_can_be_left_out_of_the_observation():
    """Without `h_{t-1}` the observation is `(r_t, c_{t-1})`; the episode is the same (up to
    rounding: the two programs fuse the network's step differently)."""
    params = ENV.params_for(WORLD, elman.init_params(jax.random.key(1), gw.N_IN, 4, 3), PATH)
    actions = jax.random.randint(jax.random.key(3), (20,), 0, 4)
    blind = GridFollow(observe_hidden=False)
    (obs, *outcome), (blind_obs, *blind_outcome) = (
        rollout(env, params, actions) for env in (ENV, blind)
    )
    assert blind_obs.shape == (20, gw.N_IN) and obs.shape == (20, gw.N_IN + 4)
    np.testing.assert_array_equal(blind_obs, obs[:, : gw.N_IN])
    (reward, term, trunc, info), (b_reward, b_term, b_trunc, b_info) = outcome, blind_outcome
    for got, want in ((b_reward, reward), (b_term, term), (b_trunc, trunc)):
        np.testing.assert_array_equal(got, want)
    for name in ("error", "distance", "completed", "moved", "following"):
        np.testing.assert_allclose(b_info[name], info[name], rtol=1e-5, atol=1e-6)
    assert blind.observation_space(params).shape == (gw.N_IN,)


def test_bad_params_are_refused():
    net = elman.init_params(jax.random.key(1), gw.N_IN, 4, 3)
    with pytest.raises(ValueError, match="world"):
        ENV.params_for(WORLD[:3], net, PATH)
    with pytest.raises(ValueError, match="path"):
        ENV.params_for(WORLD, net, PATH[:, :1])
    with pytest.raises(ValueError, match="reads"):
        ENV.params_for(WORLD, elman.init_params(jax.random.key(1), 5, 4, 3), PATH)


def test_the_default_params_are_a_usable_task():
    """gymnax clients read `env.default_params` (some even when given params)."""
    default = ENV.default_params
    assert elman.shapes(default.net) == (gw.N_IN, 80, 10)
    np.testing.assert_array_equal(default.path, PATH)
    env = LogWrapper(ENV)
    obs, state = env.reset(jax.random.key(0), default)
    assert obs.shape == ENV.observation_space(default).shape
    obs, state, reward, terminated, truncated, info = env.step(jax.random.key(1), state, 3, default)
    assert obs.shape == ENV.observation_space(default).shape and int(info["distance"]) >= 1
