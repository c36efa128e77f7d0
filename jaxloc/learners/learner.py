"""What PPO and DQN share: a learner split into `init` and `update`, and the scan that
trains it."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax


class Learner(NamedTuple):
    """`init(key, env_params) -> Runner`; `update(runner, key, env_params) -> (runner,
    metrics)`: one step of the learner. Split so that a sweep can checkpoint between
    steps; `run` scans `update`."""

    init: Callable
    update: Callable


def run(learner: Learner, steps: int, key: jax.Array, env_params):
    """`(runner, metrics)` after `steps` updates from `init`, `metrics` one row per update."""
    key_init, key_run = jax.random.split(key)
    keys = jax.random.split(key_run, steps)
    return jax.lax.scan(
        lambda r, k: learner.update(r, k, env_params), learner.init(key_init, env_params), keys
    )
