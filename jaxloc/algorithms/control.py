"""Predictive control: an anticipation network drives the robot (protocol §1, §3, §4),
and open-loop replay of a logged drive for comparison.

At step `i` the network sees `x_i = (r_i, c_i)`; the next command `c_{i+1}` is the
argmax of the mean command part of every prediction of `x_{i+1}` made within the
lookahead: `P[i, 0], P[i-1, 1], ..., P[i-L+1, L-1]`. The first command is the teacher's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxloc.envs import grid_world, sonar
from jaxloc.models import elman


def shift_and_add(pending: jax.Array, newest: jax.Array) -> jax.Array:
    """Running sums of predicted commands: `pending[k]` sums every prediction of
    `x_{i+1+k}` made within the lookahead. `pending, newest: [L, n_commands]`."""
    shifted = jnp.concatenate([pending[1:], jnp.zeros_like(pending[:1])])
    return shifted + newest


def path_tables(path: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
    """Per cell of a `size x size` grid: the largest index of `path [N, 2]` at that cell
    (-1 off the path), and whether it is within one cell (Chebyshev) of the path. One
    lookup per step instead of a search of the path."""
    index_at = (
        jnp.full((size, size), -1, jnp.int32)
        .at[path[:, 0], path[:, 1]]
        .max(jnp.arange(path.shape[0], dtype=jnp.int32))
    )
    near_path = jnp.zeros((size + 2, size + 2), bool)  # one cell of margin all round
    for dr in range(3):
        for dc in range(3):
            near_path = near_path.at[path[:, 0] + dr, path[:, 1] + dc].set(True)
    near_path = near_path[1:-1, 1:-1]
    return index_at, near_path


def attempt_draws(key: jax.Array, steps: int) -> tuple[jax.Array, jax.Array]:
    """The draws of `steps` steps of an attempt: step `i` splits the key of step `i - 1`
    into `(key, sense key, move key)`. Returns `(sense draws [steps, 3], move draws
    [steps])`."""

    def split(key, _):
        key, key_sense, key_move = jax.random.split(key, 3)
        return key, (key_sense, key_move)

    _, (sense_keys, move_keys) = jax.lax.scan(split, key, length=steps)
    return (jax.vmap(grid_world.sense_draw)(sense_keys), jax.vmap(jax.random.uniform)(move_keys))


def grid_attempt(
    key, params, world, path, gp: grid_world.GridWorldParams, lookahead: int, max_steps: int
):
    """One predictive-control attempt along `path [N, 2]` from its first cell.

    The attempt runs while the robot is within one cell (Chebyshev) of some path cell;
    it ends when it leaves, reaches the last cell, or after `max_steps` moves. With
    `gp.command_chosen="before_sensing"` the network's input at step `i` carries the
    command executed from there, predicted at step `i - 1`; with "after_sensing" it
    carries the last command executed (zero at the start), and the command predicted at
    step `i` is executed at once.
    Returns `(distance, completed)`: the furthest path index occupied and whether the
    last cell was reached.
    """
    n_in, _, horizon = elman.shapes(params)
    if not 1 <= lookahead <= horizon:
        raise ValueError(f"lookahead {lookahead} must be in 1..{horizon}")
    path = jnp.asarray(path, jnp.int32)
    last = path.shape[0] - 1
    first_action = grid_world.direction(path[0], path[1])

    index_at, near_path = path_tables(path, gp.size)
    # The loop's random draws, made ahead in bulk (cheaper than step by step): step `i`
    # splits its key in three as it always has, so the draws are the same.
    sense_draws, move_draws = attempt_draws(key, max_steps + 1)

    def cond(carry):
        step, *_, alive = carry
        return alive & (step <= max_steps)

    after_sensing = gp.command_chosen == "after_sensing"

    def body(carry):
        # `action`: the command part of this step's input (see the docstring).
        step, pos, h_prev, pending, action, best, alive = carry
        best = jnp.maximum(best, index_at[pos[0], pos[1]])
        alive = near_path[pos[0], pos[1]] & (best < last) & (step < max_steps)
        r = grid_world.sense_given(sense_draws[step], world, pos, gp)
        command = jax.nn.one_hot(action, grid_world.N_ACTIONS)
        if after_sensing:
            command = jnp.where(step == 0, 0.0, command)
        x = jnp.concatenate([r, command])
        hidden = elman.hidden_step(params, x, h_prev)
        commands = elman.some_predictions(
            params, hidden, lookahead, slice(grid_world.N_SENSORS, None)
        )
        pending = shift_and_add(pending, commands)
        next_action = jnp.argmax(pending[0])
        if after_sensing:  # executed now; the first command is the teacher's
            next_action = action = jnp.where(step == 0, first_action, next_action)
        moved = grid_world.move_given(move_draws[step], pos, action, gp)
        pos = jnp.where(alive, moved, pos)
        return step + 1, pos, hidden, pending, next_action, best, alive

    pending = jnp.zeros((lookahead, n_in - grid_world.N_SENSORS), jnp.float32)
    init = (
        jnp.int32(0),
        path[0],
        jnp.zeros_like(params["b_hidden"]),
        pending,
        first_action,
        jnp.int32(0),
        jnp.bool_(True),
    )
    *_, best, _ = jax.lax.while_loop(cond, body, init)
    return best, best == last


def grid_control(
    key, params, world, path, gp, attempts: int, lookahead: int = 1, max_steps: int = 180
):
    """`attempts` independent attempts (vmapped): `(mean distance, completion fraction)`."""
    keys = jax.random.split(key, attempts)
    distance, completed = jax.vmap(
        lambda k: grid_attempt(k, params, world, path, gp, lookahead, max_steps)
    )(keys)
    return distance.mean(), completed.mean()


def sonar_drive(
    key,
    start,
    walls,
    sp: sonar.SonarParams,
    first_command,
    policy,
    policy_state,
    goal,
    arrive_radius: float,
    max_steps: int,
):
    """Drive the sonar robot from `start` `[3]` for `max_steps` periods, or until it is
    within `arrive_radius` of `goal` `[2]` (then it stays).

    `policy(policy_state, t, readings [16], velocity [2], command) -> (next command,
    policy_state)` sees what the robot senses at step `t` and the command it executes now.
    Returns `(poses [max_steps, 3], collided [max_steps] bool, arrived_at)`, `arrived_at`
    the first step within the radius (`max_steps` if never); rows after arrival repeat
    the final pose and record no collision.
    """

    def body(carry, t):
        state, command, p_state, arrived_at = carry
        k_sense, k_move = jax.random.split(jax.random.fold_in(key, t))
        done = arrived_at < max_steps
        readings = sonar.sense(k_sense, state.pose, walls, sp)
        next_command, p_state = policy(p_state, t, readings, state.velocity, command)
        moved, collided = sonar.move(k_move, state, command, walls, sp)
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), state, moved)
        here = jnp.linalg.norm(state.pose[:2] - goal) < arrive_radius
        arrived_at = jnp.where(~done & here, t + 1, arrived_at)
        return (state, next_command, p_state, arrived_at), (state.pose, collided & ~done)

    state = sonar.SonarState(
        pose=jnp.asarray(start, jnp.float32), velocity=jnp.zeros(2, jnp.float32)
    )
    init = (state, jnp.asarray(first_command, jnp.int32), policy_state, jnp.int32(max_steps))
    (_, _, _, arrived_at), (poses, collided) = jax.lax.scan(body, init, jnp.arange(max_steps))
    return poses, collided, arrived_at


def replay_policy(commands, length):
    """Open-loop replay of logged `commands [T]` (int), STOP after the first `length`."""

    def policy(p_state, t, readings, velocity, command):
        nxt = jnp.where(
            t + 1 < length, commands[jnp.minimum(t + 1, commands.shape[0] - 1)], sonar.STOP
        )
        return nxt.astype(jnp.int32), p_state

    return policy, jnp.int32(0)


def predictive_policy(params, encoder, sp: sonar.SonarParams, lookahead: int):
    """Predictive control (protocol §1) for the sonar robot: the network sees
    `x_t = (encoder(readings), motor_vector(velocity, command))`; the next command is
    the argmax of the summed command parts of the predictions of `x_{t+1}` within the
    lookahead. `encoder` maps readings `[16]` to the sensor part `r_t`."""
    n_in, _, horizon = elman.shapes(params)
    if not 1 <= lookahead <= horizon:
        raise ValueError(f"lookahead {lookahead} must be in 1..{horizon}")

    def policy(p_state, t, readings, velocity, command):
        h_prev, pending = p_state
        x = jnp.concatenate([encoder(readings), sonar.motor_vector(velocity, command, sp)])
        hidden, out = elman.forward(params, x, h_prev)
        pending = shift_and_add(pending, out[:lookahead, n_in - sonar.N_COMMANDS :])
        return jnp.argmax(pending[0]).astype(jnp.int32), (hidden, pending)

    init = (
        jnp.zeros_like(params["b_hidden"]),
        jnp.zeros((lookahead, sonar.N_COMMANDS), jnp.float32),
    )
    return policy, init
