"""Deep Q-networks (Mnih et al. 2015) in the PureJaxRL manner: one `make_train(config,
env)` whose `train(key, env_params)` steps `num_envs` parallel environments with an
epsilon-greedy policy, stores every transition in a replay buffer held in device arrays,
and after each step takes one gradient step on a uniformly sampled minibatch against a
target network copied from the online one every `target_period` steps; all inside one
`lax.scan`. `jax.vmap(train)` trains one agent per `env_params`; `make_learner` gives
one iteration alone, for runs that checkpoint.

As in `jaxloc.learners.ppo`, an episode cut by the step limit counts as ended [ours].
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from gymnax.environments import environment

from jaxloc.learners.learner import Learner, run
from jaxloc.models import mlp


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    num_envs: int = 16
    num_iterations: int = 20_000  # steps of every environment
    buffer_size: int = 20_000  # transitions
    batch_size: int = 128
    learning_starts: int = 1_000  # transitions stored before learning starts
    target_period: int = 250  # iterations between target copies
    hidden: tuple[int, ...] = (64, 64)
    lr: float = 1e-3
    max_grad_norm: float = 10.0
    gamma: float = 0.99
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_fraction: float = 0.5  # of the iterations, over which epsilon decays linearly

    def __post_init__(self):
        for name in (
            "num_envs",
            "num_iterations",
            "buffer_size",
            "batch_size",
            "learning_starts",
            "target_period",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.learning_starts < self.batch_size:
            raise ValueError(
                f"learning_starts ({self.learning_starts}) must be at least batch_size "
                f"({self.batch_size})"
            )
        if self.buffer_size < self.learning_starts:
            raise ValueError(
                f"buffer_size ({self.buffer_size}) must hold learning_starts "
                f"({self.learning_starts}) transitions"
            )
        for name in ("gamma", "epsilon_start", "epsilon_end", "epsilon_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")

    @property
    def env_steps(self) -> int:
        """Environment steps one agent takes in training."""
        return self.num_iterations * self.num_envs


class Replay(NamedTuple):
    """A ring buffer of `capacity` transitions; `count` of them are filled."""

    obs: jax.Array  # [capacity, n_obs]
    action: jax.Array  # [capacity]
    reward: jax.Array  # [capacity]
    next_obs: jax.Array  # [capacity, n_obs]
    done: jax.Array  # [capacity] float: 1 where the episode ended, not where it was cut
    position: jax.Array  # where the next transition goes
    count: jax.Array


def empty_replay(capacity: int, n_obs: int) -> Replay:
    zeros = lambda *shape: jnp.zeros(shape, jnp.float32)  # noqa: E731
    return Replay(
        zeros(capacity, n_obs),
        jnp.zeros((capacity,), jnp.int32),
        zeros(capacity),
        zeros(capacity, n_obs),
        zeros(capacity),
        jnp.int32(0),
        jnp.int32(0),
    )


def add(replay: Replay, obs, action, reward, next_obs, done) -> Replay:
    """Store `[n, ...]` transitions after the last ones, overwriting the oldest."""
    capacity = replay.obs.shape[0]
    rows = (replay.position + jnp.arange(obs.shape[0])) % capacity
    return Replay(
        replay.obs.at[rows].set(obs),
        replay.action.at[rows].set(action),
        replay.reward.at[rows].set(reward),
        replay.next_obs.at[rows].set(next_obs),
        replay.done.at[rows].set(done),
        (replay.position + obs.shape[0]) % capacity,
        jnp.minimum(replay.count + obs.shape[0], capacity),
    )


def sample(key, replay: Replay, batch_size: int) -> Replay:
    """`batch_size` filled transitions, uniformly with replacement."""
    rows = jax.random.randint(key, (batch_size,), 0, jnp.maximum(replay.count, 1))
    return jax.tree.map(lambda a: a[rows], replay._replace(position=None, count=None))


def td_targets(target_q_next, reward, done, gamma):
    """`reward + gamma * max_a Q_target(s', a)`, without the bootstrap after an ending."""
    return reward + gamma * (1.0 - done) * jnp.max(target_q_next, axis=-1)


def target_update(online, target, iteration, period: int):
    """The target network: a copy of `online` after every `period` iterations."""
    copy = (iteration + 1) % period == 0
    return jax.tree.map(lambda o, t: jnp.where(copy, o, t), online, target)


def epsilon(iteration, config: DQNConfig):
    """Linear decay from `epsilon_start` to `epsilon_end`, then constant."""
    span = jnp.maximum(config.epsilon_fraction * config.num_iterations, 1.0)
    frac = jnp.clip(iteration / span, 0.0, 1.0)
    return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


class Runner(NamedTuple):
    """One agent's training state between iterations."""

    q: dict
    target_q: dict
    opt_state: optax.OptState
    replay: Replay
    obs: jax.Array  # [num_envs, n_obs]
    env_state: environment.EnvState
    episode_return: jax.Array  # [num_envs] of the running episodes
    iteration: jax.Array  # int32: iterations done


def make_learner(config: DQNConfig, env: environment.Environment) -> Learner:
    """The learner's two steps. `metrics` of an iteration: `return`, `episodes`,
    `completed` and `distance` of the episodes that ended at it (sums over the
    environments; divide by `episodes`)."""
    c = config
    optimiser = optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(c.lr))
    step_envs = jax.vmap(env.step, (0, 0, 0, None))

    def loss(q, target_q, batch: Replay):
        chosen = jnp.take_along_axis(mlp.apply(q, batch.obs), batch.action[:, None], -1)[:, 0]
        target = td_targets(mlp.apply(target_q, batch.next_obs), batch.reward, batch.done, c.gamma)
        return 0.5 * jnp.mean((chosen - jax.lax.stop_gradient(target)) ** 2)

    def init(key, env_params) -> Runner:
        n_obs = env.observation_space(env_params).shape[0]
        key_init, key_reset = jax.random.split(key)
        q = mlp.init(key_init, (n_obs, *c.hidden, env.num_actions))
        obs, state = jax.vmap(env.reset, (0, None))(
            jax.random.split(key_reset, c.num_envs), env_params
        )
        replay = empty_replay(c.buffer_size, n_obs)
        zeros = jnp.zeros((c.num_envs,), jnp.float32)
        return Runner(q, q, optimiser.init(q), replay, obs, state, zeros, jnp.int32(0))

    def update(runner: Runner, key, env_params):
        q, target_q, opt_state, replay, obs, state, episode_return, iteration = runner
        key_explore, key_random, key_step, key_sample = jax.random.split(key, 4)
        greedy = jnp.argmax(mlp.apply(q, obs), axis=-1)
        random = jax.random.randint(key_random, greedy.shape, 0, env.num_actions)
        explore = jax.random.uniform(key_explore, greedy.shape) < epsilon(iteration, c)
        action = jnp.where(explore, random, greedy)
        next_obs, state, reward, terminated, truncated, info = step_envs(
            jax.random.split(key_step, c.num_envs), state, action, env_params
        )
        done = terminated | truncated
        # The step limit truncates: bootstrap from the episode's last observation (gymnax
        # returns the next episode's first as `next_obs`); only a true end does not.
        final_obs = info["final_observation"]
        replay = add(replay, obs, action, reward, final_obs, terminated.astype(jnp.float32))

        def learn(q, opt_state):
            batch = sample(key_sample, replay, c.batch_size)
            grads = jax.grad(loss)(q, target_q, batch)
            updates, opt_state = optimiser.update(grads, opt_state, q)
            return optax.apply_updates(q, updates), opt_state

        q, opt_state = jax.lax.cond(
            replay.count >= c.learning_starts, learn, lambda q, s: (q, s), q, opt_state
        )
        target_q = target_update(q, target_q, iteration, c.target_period)
        episode_return = episode_return + reward
        metrics = {
            "return": jnp.sum(jnp.where(done, episode_return, 0.0)),
            "episodes": jnp.sum(done.astype(jnp.float32)),
            "completed": jnp.sum((done & info["completed"]).astype(jnp.float32)),
            "distance": jnp.sum(jnp.where(done, info["distance"], 0).astype(jnp.float32)),
        }
        episode_return = jnp.where(done, 0.0, episode_return)
        runner = Runner(
            q, target_q, opt_state, replay, next_obs, state, episode_return, iteration + 1
        )
        return runner, metrics

    return Learner(init, update)


def make_train(config: DQNConfig, env: environment.Environment):
    """`train(key, env_params) -> (q_params, metrics)`: `config.num_iterations`
    iterations of `make_learner`, `metrics` with one row per iteration."""
    learner = make_learner(config, env)

    def train(key, env_params):
        runner, metrics = run(learner, config.num_iterations, key, env_params)
        return runner.q, metrics

    return train


def greedy_policy(q):
    """`obs -> action`: the action of highest Q value."""
    return lambda obs: jnp.argmax(mlp.apply(q, obs), axis=-1)
