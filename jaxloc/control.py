"""Predictive control: an anticipation network drives the robot (SPEC.md §1, §3).

At step `i` the network sees `x_i = (r_i, c_i)`; the next command `c_{i+1}` is the
argmax of the mean command part of every prediction of `x_{i+1}` made within the
lookahead: `P[i, 0], P[i-1, 1], ..., P[i-L+1, L-1]`. The first command is the teacher's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxloc import elman
from jaxloc.envs import grid_world


def shift_and_add(pending: jax.Array, newest: jax.Array) -> jax.Array:
    """Running sums of predicted commands: `pending[k]` sums every prediction of
    `x_{i+1+k}` made within the lookahead. `pending, newest: [L, n_commands]`."""
    shifted = jnp.concatenate([pending[1:], jnp.zeros_like(pending[:1])])
    return shifted + newest


def grid_attempt(key, params, world, path, gp: grid_world.GridWorldParams, lookahead: int,
                 max_steps: int):
    """One predictive-control attempt along `path [N, 2]` from its first cell.

    The attempt runs while the robot is within one cell (Chebyshev) of some path cell;
    it ends when it leaves, reaches the last cell, or after `max_steps` moves.
    Returns `(distance, completed)`: the furthest path index occupied and whether the
    last cell was reached.
    """
    n_in, _, horizon = elman.shapes(params)
    if not 1 <= lookahead <= horizon:
        raise ValueError(f"lookahead {lookahead} must be in 1..{horizon}")
    path = jnp.asarray(path, jnp.int32)
    last = path.shape[0] - 1
    first_action = grid_world.direction(path[0], path[1])

    def cond(carry):
        step, *_, alive = carry
        return alive & (step <= max_steps)

    def body(carry):
        step, key, pos, h_prev, pending, action, best, alive = carry
        key, key_sense, key_move = jax.random.split(key, 3)
        on_path = jnp.all(path == pos[None, :], axis=-1)
        best = jnp.maximum(best, jnp.max(jnp.where(on_path, jnp.arange(last + 1), -1)))
        near = jnp.any(jnp.max(jnp.abs(path - pos[None, :]), axis=-1) <= 1)
        alive = near & (best < last) & (step < max_steps)
        r = grid_world.sense(key_sense, world, pos, gp)
        x = jnp.concatenate([r, jax.nn.one_hot(action, grid_world.N_ACTIONS)])
        hidden, out = elman.forward(params, x, h_prev)
        pending = shift_and_add(pending, out[:lookahead, grid_world.N_SENSORS:])
        next_action = jnp.argmax(pending[0])
        pos = jnp.where(alive, grid_world.move(key_move, pos, action, gp), pos)
        return step + 1, key, pos, hidden, pending, next_action, best, alive

    pending = jnp.zeros((lookahead, n_in - grid_world.N_SENSORS), jnp.float32)
    init = (jnp.int32(0), key, path[0], jnp.zeros_like(params["b_hidden"]), pending,
            first_action, jnp.int32(0), jnp.bool_(True))
    *_, best, _ = jax.lax.while_loop(cond, body, init)
    return best, best == last


def grid_control(key, params, world, path, gp, attempts: int, lookahead: int = 1,
                 max_steps: int = 180):
    """`attempts` independent attempts (vmapped): `(mean distance, completion fraction)`."""
    keys = jax.random.split(key, attempts)
    distance, completed = jax.vmap(
        lambda k: grid_attempt(k, params, world, path, gp, lookahead, max_steps)
    )(keys)
    return distance.mean(), completed.mean()
