"""What jaxloc's worlds add to gymnax's `Environment`: the pieces an anticipation network
and the algorithms of `jaxloc.algorithms` drive a robot with, in any world."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from gymnax.environments import environment


class RobotEnvironment(environment.Environment):
    """A gymnax environment whose step is a move, then noisy sensing:

    * `transition(key, state, action, params) -> (state, info)`: the move alone;
    * `observe(key, state, action, params) -> obs`: sensing, noisy with `key`;
    * `motor(state, action, params)`: the motor part of a network's input for `action`.

    `step_env` splits its key into `(key_move, key_sense)` and is `transition` then
    `observe`. The reward is always 0 (the task reward belongs to the learner) and nothing
    terminates: an episode ends by the step limit.
    """

    def step_env(self, key: jax.Array, state, action, params):
        key_move, key_sense = jax.random.split(key)
        state, info = self.transition(key_move, state, action, params)
        obs = self.observe(key_sense, state, action, params)
        obs, state = self._apply_transition_gradient_policy(obs, state)
        return obs, state, jnp.float32(0.0), jnp.bool_(False), info

    def transition(self, key: jax.Array, state, action, params):
        raise NotImplementedError

    def observe(self, key: jax.Array, state, action, params):
        raise NotImplementedError

    def motor(self, state, action, params) -> jax.Array:
        raise NotImplementedError
