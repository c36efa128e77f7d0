"""Greedy evaluation of a learned policy on a path-following task: attempts from the
task's start, each until its episode ends, reporting how far it followed the path. As in
the thesis' evaluation, the error limit that ends a training episode does not end an
attempt: only the step limit does (and whatever else the task ends on)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from gymnax.environments import environment


def greedy_attempts(
    key: jax.Array,
    policy: Callable[[jax.Array], jax.Array],
    env: environment.Environment,
    env_params,
    attempts: int,
    max_steps: int,
    end_on_error: bool = False,
) -> dict[str, jax.Array]:
    """Run `attempts` episodes of `policy (obs [n_obs] -> action [])`, each for at most
    `max_steps` steps (at least the task's step limit, so each attempt ends), and, with
    `end_on_error`, ended by the task's error limit as a training episode is. Returns
    the per-attempt `distance`, `completed` and `steps` reported at each episode's end."""
    if not end_on_error:  # an error limit no error exceeds
        env_params = env_params.replace(thresholds=env_params.thresholds.replace(end_above=jnp.inf))

    def attempt(key):
        key_reset, key_steps = jax.random.split(key)
        obs, state = env.reset(key_reset, env_params)
        init = (obs, state, jnp.bool_(False), jnp.int32(0), jnp.bool_(False), jnp.int32(0))

        def body(carry, key):
            obs, state, over, distance, completed, steps = carry
            obs, state, _, terminated, truncated, info = env.step(
                key, state, policy(obs), env_params
            )
            ends = ~over & (terminated | truncated)
            distance = jnp.where(ends, info["distance"], distance)
            completed = jnp.where(ends, info["completed"], completed)
            steps = steps + (~over).astype(jnp.int32)
            return (obs, state, over | ends, distance, completed, steps), None

        carry, _ = jax.lax.scan(body, init, jax.random.split(key_steps, max_steps))
        _, _, _, distance, completed, steps = carry
        return {"distance": distance, "completed": completed, "steps": steps}

    return jax.vmap(attempt)(jax.random.split(key, attempts))
