"""PPO and DQN (`jaxloc.learners`): their pieces against hand-computed answers and a
plain-Python reference, and both solving the straight-path instance of the task."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from follow_helpers import STRAIGHT_CELLS, straight_params

from jaxloc.learners import dqn, evaluate, ppo
from jaxloc.models import mlp
from jaxloc.tasks.anticipation import Thresholds
from jaxloc.tasks.follow import GridFollow


def test_gae_matches_a_python_loop():
    rng = np.random.default_rng(0)
    t, n, gamma, lam = 7, 3, 0.9, 0.8
    rewards, values = rng.normal(size=(t, n)), rng.normal(size=(t, n))
    dones = (rng.random((t, n)) < 0.3).astype(np.float64)
    last = rng.normal(size=n)
    want = np.zeros((t, n))
    following, next_value = np.zeros(n), last
    for i in reversed(range(t)):
        delta = rewards[i] + gamma * next_value * (1 - dones[i]) - values[i]
        following = delta + gamma * lam * (1 - dones[i]) * following
        want[i], next_value = following, values[i]
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    adv, target = ppo.gae(f32(rewards), f32(values), f32(dones), f32(last), gamma, lam)
    np.testing.assert_allclose(adv, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(target, want + values, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n_in, n_out", [(87, 64), (64, 64), (4, 64)])
def test_orthogonal_weights(n_in, n_out):
    """Orthonormal columns (rows when wider than tall) times the gain, batched by vmap, and
    distinct per key."""
    keys = jax.random.split(jax.random.key(0), 3)
    w = np.asarray(jax.vmap(lambda k: mlp.orthogonal(k, n_in, n_out, 2.0))(keys))
    assert w.shape == (3, n_in, n_out)
    for m in w:
        gram = m.T @ m if n_in >= n_out else m @ m.T
        np.testing.assert_allclose(gram, 4.0 * np.eye(min(n_in, n_out)), atol=1e-5)
    assert not np.allclose(w[0], w[1])


def test_ppo_objective_by_hand():
    """Uniform policy over two actions. Sample 0: the collecting policy had the same
    probability (ratio 1), advantage +1 after normalising. Sample 1: it had 0.25 (ratio
    2), advantage -1, so the unclipped term -2 is the smaller one and counts."""
    batch = ppo.Batch(
        obs=jnp.zeros((2, 1)),
        action=jnp.array([0, 1]),
        log_prob=jnp.log(jnp.array([0.5, 0.25])),
        advantage=jnp.array([3.0, 1.0]),  # normalised: (+1, -1)
        target=jnp.array([1.0, 1.0]),
    )
    loss, (actor, critic, entropy) = ppo.objective(
        jnp.zeros((2, 2)), jnp.array([0.5, 0.0]), batch, clip_eps=0.2, vf_coef=0.5, ent_coef=0.01
    )
    assert actor == pytest.approx(-(1.0 - 2.0) / 2, rel=1e-6)
    assert critic == pytest.approx(0.5 * (0.25 + 1.0) / 2, rel=1e-6)
    assert entropy == pytest.approx(math.log(2.0), rel=1e-6)
    assert loss == pytest.approx(0.5 + 0.5 * 0.3125 - 0.01 * math.log(2.0), rel=1e-6)
    # A ratio above 1 + clip with a positive advantage is clipped: no gain past 1.2.
    ahead = batch._replace(log_prob=jnp.log(jnp.array([0.25, 0.5])))  # ratios (2, 1)
    _, (actor, _, _) = ppo.objective(jnp.zeros((2, 2)), jnp.zeros(2), ahead, 0.2, 0.5, 0.01)
    assert actor == pytest.approx(-(1.2 * 1.0 + 1.0 * -1.0) / 2, rel=1e-6)


def test_a_truncated_episode_bootstraps_from_its_last_observation():
    """Three steps of reward 1, cut by the time limit, after which the critic values the
    last observation at 5: with lambda 1 the targets are the hand-computed returns
    `sum gamma^k r + gamma^(3-t) * 5`. Had the episode terminated, no 5."""
    gamma, rewards = 0.9, jnp.ones(3)
    ends = jnp.array([False, False, True])
    for terminated, tail in [(False, 5.0), (True, 0.0)]:
        term = ends & terminated
        reward = ppo.bootstrapped_reward(rewards, term, ends, jnp.full(3, 5.0), gamma)
        _, targets = ppo.gae(reward, jnp.zeros(3), ends.astype(jnp.float32), 99.0, gamma, 1.0)
        want = [sum(gamma**k for k in range(3 - t)) + gamma ** (3 - t) * tail for t in range(3)]
        np.testing.assert_allclose(targets, want, rtol=1e-6)


def test_dqn_stores_a_cut_episode_as_going_on_from_its_last_observation():
    """No error ends an episode here (threshold 1e9), so every third step is cut by the
    time limit: the buffer marks none as an end and holds each cut step's own next
    observation (its last command), not the next episode's first (no command yet)."""
    params = straight_params(max_steps=3).replace(thresholds=Thresholds(end_above=1e9))
    config = dqn.DQNConfig(
        num_envs=1, buffer_size=16, batch_size=8, learning_starts=16, hidden=(4,)
    )
    learner = dqn.make_learner(config, GridFollow())
    runner = learner.init(jax.random.key(0), params)
    for i in range(6):
        runner, metrics = learner.update(runner, jax.random.key(i), params)
    replay = runner.replay
    np.testing.assert_array_equal(replay.done[:6], 0.0)
    motor = slice(3, 7)  # c_{t-1} of the observation
    for cut in (2, 5):
        assert float(replay.next_obs[cut, motor].sum()) == 1.0  # its last command
    np.testing.assert_array_equal(replay.obs[3, motor], 0.0)  # the next episode's start


def test_dqn_targets_and_target_copies():
    q_next = jnp.array([[1.0, 3.0], [2.0, -1.0]])
    got = dqn.td_targets(q_next, jnp.array([0.5, 1.0]), jnp.array([0.0, 1.0]), 0.9)
    np.testing.assert_allclose(got, [0.5 + 0.9 * 3.0, 1.0])
    online, target = {"w": jnp.ones(3)}, {"w": jnp.zeros(3)}
    copies = [float(dqn.target_update(online, target, i, 4)["w"][0]) for i in range(9)]
    assert copies == [0, 0, 0, 1, 0, 0, 0, 1, 0]


def test_replay_is_a_ring():
    replay = dqn.empty_replay(5, 2)
    for start in (0, 3):
        obs = jnp.repeat(jnp.arange(start, start + 3, dtype=jnp.float32)[:, None], 2, axis=1)
        replay = dqn.add(replay, obs, jnp.arange(3), jnp.ones(3), obs + 1, jnp.zeros(3))
    np.testing.assert_array_equal(replay.obs[:, 0], [5, 1, 2, 3, 4])  # 5 overwrote 0
    assert int(replay.position) == 1 and int(replay.count) == 5
    batch = dqn.sample(jax.random.key(0), replay, 64)
    np.testing.assert_array_equal(batch.next_obs, batch.obs + 1)


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="num_minibatches"):
        ppo.PPOConfig(num_envs=3, num_steps=5, num_minibatches=2)
    with pytest.raises(ValueError, match="gamma"):
        ppo.PPOConfig(gamma=1.5)
    with pytest.raises(ValueError, match="learning_starts"):
        dqn.DQNConfig(batch_size=64, learning_starts=32)
    with pytest.raises(ValueError, match="buffer_size"):
        dqn.DQNConfig(buffer_size=100, learning_starts=500)


def _greedy_completion(policy, params, attempts=20):
    out = evaluate.greedy_attempts(jax.random.key(7), policy, GridFollow(), params, attempts, 20)
    return out


PPO_SMALL = ppo.PPOConfig(num_envs=8, num_steps=16, num_updates=25, hidden=(16,), lr=1e-2)
DQN_SMALL = dqn.DQNConfig(
    num_envs=4,
    num_iterations=600,
    buffer_size=2_000,
    batch_size=32,
    learning_starts=64,
    target_period=50,
    hidden=(16,),
    epsilon_fraction=0.3,
)


@pytest.mark.parametrize(
    "learner, config", [(ppo, PPO_SMALL), (dqn, DQN_SMALL)], ids=["ppo", "dqn"]
)
def test_learner_solves_the_straight_path(learner, config):
    """Only RIGHT keeps the stub network's error near 0; anything else ends the episode.
    Two agents, vmapped, each learn to follow the path to its end."""
    params = straight_params()
    env = GridFollow()
    train = jax.jit(jax.vmap(learner.make_train(config, env), (0, None)))
    weights, metrics = train(jax.random.split(jax.random.key(0), 2), params)
    for i in range(2):
        agent = jax.tree.map(lambda a, i=i: a[i], weights)
        out = _greedy_completion(learner.greedy_policy(agent), params)
        assert bool(out["completed"].all())
        np.testing.assert_array_equal(out["distance"], STRAIGHT_CELLS)
    # Training returns rose: the late episodes lasted longer than the early ones.
    early = metrics["return"][:, : len(metrics["return"][0]) // 5]
    late = metrics["return"][:, -len(metrics["return"][0]) // 5 :]
    assert float(late.sum()) > float(early.sum())


def test_greedy_attempts_report_each_episode_once():
    """A policy that always goes RIGHT completes every attempt. One that goes DOWN errs at
    once: its attempts go on to the step limit (the thesis' evaluation), or with
    `end_on_error` end at their second step as a training episode does. Its first cell is
    beside path cell 1 (which the band rule counts) and its second leaves the band."""
    params = straight_params(max_steps=10)
    env = GridFollow()
    right = evaluate.greedy_attempts(jax.random.key(0), lambda o: 3, env, params, 4, 30)
    assert right["completed"].all() and (right["steps"] == 10).all()
    down = evaluate.greedy_attempts(jax.random.key(0), lambda o: 1, env, params, 4, 30)
    assert not down["completed"].any() and (down["distance"] == 1).all()
    assert (down["steps"] == 10).all()
    cut = evaluate.greedy_attempts(jax.random.key(0), lambda o: 1, env, params, 4, 30, True)
    assert (cut["steps"] == 2).all() and (cut["distance"] == 1).all()
    on_path = params.replace(progress="on_path")
    old_rule = evaluate.greedy_attempts(jax.random.key(0), lambda o: 1, env, on_path, 4, 30)
    assert (old_rule["distance"] == 0).all()
