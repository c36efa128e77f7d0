"""Imitation over an anticipation network's state (beyond the thesis): a policy that maps
what a task observes before it acts, `(r_t, c_{t-1}, h_{t-1})`, to the teacher's command
`c_t`, fitted by cross-entropy on the logs the network itself learned from. The network's
context already tells where the robot is along its path; imitation reads that out
without a single environment step.

`Demonstrations` are the observations a task gives along teacher logs with the teacher's
commands (`FollowTask.demonstrations`); padding rows have weight 0. The learner is
`jaxloc.learners.learner`'s: `make_learner(config, n_obs, n_actions)` whose `init` and
`update` read the demonstrations where the reinforcement learners read the task's
parameters; an update is one Adam step on a minibatch drawn with replacement, in
proportion to the weights.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxloc.learners.learner import Learner
from jaxloc.models import mlp


@dataclasses.dataclass(frozen=True)
class ImitationConfig:
    hidden: tuple[int, ...] = (64, 64)  # () fits a linear (softmax) policy
    lr: float = 1e-3
    batch_size: int = 256  # demonstration steps per update
    num_updates: int = 2000

    def __post_init__(self):
        for name in ("batch_size", "num_updates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden layers need at least one unit, got {self.hidden}")


class Demonstrations(NamedTuple):
    """What a policy is fitted to, one row per demonstrated step."""

    obs: jax.Array  # [N, n_obs] the task's observation before the teacher acted
    action: jax.Array  # [N] int32, the teacher's command
    weight: jax.Array  # [N] float32, 1 for a demonstrated step, 0 for padding


class Runner(NamedTuple):
    params: mlp.Layers
    opt_state: optax.OptState


def cross_entropy(params: mlp.Layers, obs, action, weight):
    """Weighted mean cross-entropy of the policy's logits against `action`, and the
    weighted share of steps where its most likely action is the teacher's."""
    logits = mlp.apply(params, obs)
    log_p = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=-1)[:, 0]
    total = jnp.maximum(weight.sum(), 1e-12)
    hits = (jnp.argmax(logits, axis=-1) == action).astype(jnp.float32)
    return -jnp.sum(weight * log_p) / total, jnp.sum(weight * hits) / total


def make_learner(config: ImitationConfig, n_obs: int, n_actions: int) -> Learner:
    """`init(key, demos) -> Runner`; `update(runner, key, demos) -> (runner, metrics)`,
    `metrics` the minibatch's `loss` and `accuracy` before the step."""
    c = config
    optimiser = optax.adam(c.lr)

    def init(key, demos: Demonstrations) -> Runner:
        del demos
        params = mlp.init(key, (n_obs, *c.hidden, n_actions))
        return Runner(params, optimiser.init(params))

    def update(runner: Runner, key, demos: Demonstrations):
        p = demos.weight / jnp.maximum(demos.weight.sum(), 1e-12)
        rows = jax.random.choice(key, demos.weight.shape[0], (c.batch_size,), p=p)
        batch = (demos.obs[rows], demos.action[rows], jnp.ones((c.batch_size,), jnp.float32))
        (loss, accuracy), grads = jax.value_and_grad(cross_entropy, has_aux=True)(
            runner.params, *batch
        )
        updates, opt_state = optimiser.update(grads, runner.opt_state, runner.params)
        params = optax.apply_updates(runner.params, updates)
        return Runner(params, opt_state), {"loss": loss, "accuracy": accuracy}

    return Learner(init, update)


def greedy_policy(params: mlp.Layers):
    """`obs -> action`: the most likely command."""
    return lambda obs: jnp.argmax(mlp.apply(params, obs), axis=-1)
