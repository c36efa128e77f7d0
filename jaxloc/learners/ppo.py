"""Proximal policy optimisation (Schulman et al. 2017) in the PureJaxRL manner: one
`make_train(config, env)` whose `train(key, env_params)` runs `num_updates` updates in
one `lax.scan`. Each update collects `num_steps` steps from `num_envs` parallel
environments, computes generalised advantage estimates and takes `update_epochs` epochs
of minibatch steps on the clipped objective. `jax.vmap(train)` trains one agent per
`env_params`; `make_learner` gives the update alone, for runs that checkpoint.

The actor and the critic are separate MLPs (`jaxloc.models.mlp`). An episode cut by
the step limit is truncated, not ended: the reward there bootstraps from the critic's
value of the episode's last observation (`bootstrapped_reward`). A learner can start
from a given actor and be held near it by a KL penalty (`anchor_coef`, `init(actor=)`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from gymnax.environments import environment

from jaxloc.learners.learner import Learner, run
from jaxloc.models import mlp


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    num_envs: int = 16
    num_steps: int = 64  # steps per environment and update
    num_updates: int = 200
    update_epochs: int = 4
    num_minibatches: int = 4
    hidden: tuple[int, ...] = (64, 64)
    lr: float = 2.5e-4
    anneal_lr: bool = True  # linear decay to 0 over the updates
    max_grad_norm: float = 0.5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    # Weight of the mean KL(policy || anchor) in the loss, for a learner started from a
    # given actor (the anchor, `init(..., actor=)`); ignored without one.
    anchor_coef: float = 0.0

    def __post_init__(self):
        for name in ("num_envs", "num_steps", "num_updates", "update_epochs", "num_minibatches"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValueError(
                f"num_minibatches ({self.num_minibatches}) must divide num_envs * num_steps "
                f"({self.num_envs * self.num_steps})"
            )
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.lr <= 0 or self.clip_eps <= 0:
            raise ValueError("lr and clip_eps must be positive")
        if self.anchor_coef < 0:
            raise ValueError(f"anchor_coef must be >= 0, got {self.anchor_coef}")

    @property
    def env_steps(self) -> int:
        """Environment steps one agent takes in training."""
        return self.num_updates * self.num_steps * self.num_envs


class Batch(NamedTuple):
    """What the objective reads, one row per collected step."""

    obs: jax.Array  # [B, n_obs]
    action: jax.Array  # [B]
    log_prob: jax.Array  # [B] of the action under the collecting policy
    advantage: jax.Array  # [B]
    target: jax.Array  # [B] the critic's regression target


def init_params(key: jax.Array, n_obs: int, n_actions: int, hidden=(64, 64)) -> dict:
    """`{"actor": layers, "critic": layers}`: the actor's output gain is 0.01 (near
    uniform policy at the start), the critic's 1."""
    k_actor, k_critic = jax.random.split(key)
    return {
        "actor": mlp.init(k_actor, (n_obs, *hidden, n_actions), out_scale=0.01),
        "critic": mlp.init(k_critic, (n_obs, *hidden, 1), out_scale=1.0),
    }


def actor_critic(params: dict, obs: jax.Array):
    """`obs [..., n_obs]` -> `(logits [..., n_actions], value [...])`."""
    return mlp.apply(params["actor"], obs), mlp.apply(params["critic"], obs)[..., 0]


def gae(rewards, values, dones, last_value, gamma, lam):
    """Generalised advantage estimates over `[T, ...]` steps: `dones[t]` says the episode
    ended at step `t` (no bootstrap from `t + 1`); `last_value [...]` is the critic's value
    of the observation after the last step. Returns `(advantages, targets)`, both
    `[T, ...]`, `targets = advantages + values`."""

    def backwards(carry, step):
        next_advantage, next_value = carry
        reward, value, done = step
        live = 1.0 - done
        delta = reward + gamma * next_value * live - value
        advantage = delta + gamma * lam * live * next_advantage
        return (advantage, value), advantage

    init = (jnp.zeros_like(last_value), last_value)
    _, advantages = jax.lax.scan(backwards, init, (rewards, values, dones), reverse=True)
    return advantages, advantages + values


def bootstrapped_reward(reward, terminated, truncated, final_value, gamma):
    """The reward `gae` sees: at a step the time limit truncated (and that did not
    terminate), `reward + gamma * V(final observation)`, the return the episode would
    have gone on to earn; elsewhere `reward`. `gae` still cuts the episode there."""
    return reward + gamma * jnp.where(truncated & ~terminated, final_value, 0.0)


def kl_to_anchor(logits, anchor_logits):
    """Mean over the batch of KL(pi || pi_anchor) between the policies of `logits` and
    `anchor_logits`, both `[B, n_actions]`."""
    log_p, log_q = jax.nn.log_softmax(logits), jax.nn.log_softmax(anchor_logits)
    return jnp.mean(jnp.sum(jnp.exp(log_p) * (log_p - log_q), axis=-1))


def _log_prob(logits, action):
    """`log pi(action)` of `logits [B, n_actions]` and `action [B]`."""
    return jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=-1)[:, 0]


def objective(logits, values, batch: Batch, clip_eps, vf_coef, ent_coef):
    """The clipped PPO loss of `logits [B, n_actions]` and `values [B]` on `batch`, with
    the advantages normalised over the batch. Returns `(loss, (actor, critic, entropy))`."""
    log_probs = jax.nn.log_softmax(logits)
    ratio = jnp.exp(_log_prob(logits, batch.action) - batch.log_prob)
    advantage = (batch.advantage - batch.advantage.mean()) / (batch.advantage.std() + 1e-8)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    actor = -jnp.mean(jnp.minimum(ratio * advantage, clipped * advantage))
    critic = 0.5 * jnp.mean((values - batch.target) ** 2)
    entropy = -jnp.mean(jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1))
    return actor + vf_coef * critic - ent_coef * entropy, (actor, critic, entropy)


class Runner(NamedTuple):
    """One agent's training state between updates."""

    params: dict
    opt_state: optax.OptState
    obs: jax.Array  # [num_envs, n_obs]
    env_state: environment.EnvState
    episode_return: jax.Array  # [num_envs] of the running episodes
    anchor: mlp.Layers | None = None  # the actor the policy is held near, if any


def make_learner(config: PPOConfig, env: environment.Environment) -> Learner:
    """The learner's two steps. `metrics` of an update: `return`, `episodes`,
    `completed` and `distance` of the episodes that ended in it (sums over its steps and
    environments; divide by `episodes`)."""
    c = config
    n_batch = c.num_envs * c.num_steps

    def schedule(count):
        done = count // (c.num_minibatches * c.update_epochs)
        return c.lr * (1.0 - done / c.num_updates) if c.anneal_lr else c.lr

    optimiser = optax.chain(
        optax.clip_by_global_norm(c.max_grad_norm), optax.adam(schedule, eps=1e-5)
    )
    step_envs = jax.vmap(env.step, (0, 0, 0, None))

    def loss(params, batch, anchor):
        logits, values = actor_critic(params, batch.obs)
        total, parts = objective(logits, values, batch, c.clip_eps, c.vf_coef, c.ent_coef)
        if anchor is None:
            return total, parts
        kl = kl_to_anchor(logits, mlp.apply(anchor, batch.obs))
        return total + c.anchor_coef * kl, parts

    def init(key, env_params, actor=None) -> Runner:
        """A fresh learner; with `actor` (layers of `init_params`' actor shape) its
        policy starts as `actor` and, for `anchor_coef > 0`, is held near it."""
        n_obs = env.observation_space(env_params).shape[0]
        key_init, key_reset = jax.random.split(key)
        params = init_params(key_init, n_obs, env.num_actions, c.hidden)
        if actor is not None:
            params = {**params, "actor": actor}
        obs, state = jax.vmap(env.reset, (0, None))(
            jax.random.split(key_reset, c.num_envs), env_params
        )
        zeros = jnp.zeros((c.num_envs,), jnp.float32)
        anchor = actor if actor is not None and c.anchor_coef > 0 else None
        return Runner(params, optimiser.init(params), obs, state, zeros, anchor)

    def collect(params, env_params, carry, key):
        obs, state, episode_return = carry
        key_act, key_step = jax.random.split(key)
        logits, value = actor_critic(params, obs)
        action = jax.random.categorical(key_act, logits)
        log_prob = _log_prob(logits, action)
        keys = jax.random.split(key_step, c.num_envs)
        next_obs, state, reward, terminated, truncated, info = step_envs(
            keys, state, action, env_params
        )
        done = terminated | truncated
        _, final_value = actor_critic(params, info["final_observation"])
        target_reward = bootstrapped_reward(reward, terminated, truncated, final_value, c.gamma)
        episode_return = episode_return + reward
        ended = {
            "return": jnp.where(done, episode_return, 0.0),
            "episodes": done.astype(jnp.float32),
            "completed": (done & info["completed"]).astype(jnp.float32),
            "distance": jnp.where(done, info["distance"], 0).astype(jnp.float32),
        }
        episode_return = jnp.where(done, 0.0, episode_return)
        step = (obs, action, log_prob, value, target_reward, done.astype(jnp.float32))
        return (next_obs, state, episode_return), (step, ended)

    def minibatch_step(anchor, carry, batch):
        params, opt_state = carry
        grads, _ = jax.grad(loss, has_aux=True)(params, batch, anchor)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), None

    def epoch(anchor, carry, key):
        params, opt_state, batch = carry
        order = jax.random.permutation(key, n_batch)
        shuffled = jax.tree.map(
            lambda a: a[order].reshape(c.num_minibatches, -1, *a.shape[1:]), batch
        )
        (params, opt_state), _ = jax.lax.scan(
            functools.partial(minibatch_step, anchor), (params, opt_state), shuffled
        )
        return (params, opt_state, batch), None

    def update(runner: Runner, key, env_params):
        params, opt_state = runner.params, runner.opt_state
        key_collect, key_epochs = jax.random.split(key)
        (obs, state, episode_return), (steps, ended) = jax.lax.scan(
            functools.partial(collect, params, env_params),
            (runner.obs, runner.env_state, runner.episode_return),
            jax.random.split(key_collect, c.num_steps),
        )
        step_obs, action, log_prob, value, reward, done = steps
        _, last_value = actor_critic(params, obs)
        advantage, target = gae(reward, value, done, last_value, c.gamma, c.gae_lambda)
        flat = lambda a: a.reshape(n_batch, *a.shape[2:])  # noqa: E731
        batch = Batch(*map(flat, (step_obs, action, log_prob, advantage, target)))
        (params, opt_state, _), _ = jax.lax.scan(
            functools.partial(epoch, runner.anchor),
            (params, opt_state, batch),
            jax.random.split(key_epochs, c.update_epochs),
        )
        metrics = jax.tree.map(jnp.sum, ended)
        return Runner(params, opt_state, obs, state, episode_return, runner.anchor), metrics

    return Learner(init, update)


def make_train(config: PPOConfig, env: environment.Environment):
    """`train(key, env_params) -> (params, metrics)`: `config.num_updates` updates of
    `make_learner`, `metrics` with one row per update."""
    learner = make_learner(config, env)

    def train(key, env_params):
        runner, metrics = run(learner, config.num_updates, key, env_params)
        return runner.params, metrics

    return train


def greedy_policy(params: dict):
    """`obs -> action`: the actor's most likely action."""
    return lambda obs: jnp.argmax(actor_critic(params, obs)[0], axis=-1)
