"""Predictive control: an anticipation network drives the robot (protocol §1, §3, §4),
and open-loop replay of a logged drive for comparison.

At step `i` the network sees `x_i = (r_i, c_i)`; the next command `c_{i+1}` is the
argmax of the mean command part of every prediction of `x_{i+1}` made within the
lookahead: `P[i, 0], P[i-1, 1], ..., P[i-L+1, L-1]`. The first command is the teacher's.

One rollout drives any environment of `jaxloc.envs` through its gymnax protocol
(`observe`, `transition`, `motor`); what a drive reports (progress along the taught path)
is the caller's `track`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxloc.models import elman

Policy = Callable  # (policy_state, t, obs, env_state) -> (command executed now, policy_state)
Track = Callable  # (stats, t, env_state, info) -> (stats, goes_on)


def shift_and_add(pending: jax.Array, newest: jax.Array) -> jax.Array:
    """Running sums of predicted commands: `pending[k]` sums every prediction of
    `x_{i+1+k}` made within the lookahead. `pending, newest: [L, n_commands]`."""
    shifted = jnp.concatenate([pending[1:], jnp.zeros_like(pending[:1])])
    return shifted + newest


def chained_keys(key: jax.Array, steps: int) -> Callable:
    """Step keys where step `i` splits the key of step `i - 1` into `(key, sense key, move
    key)`: `t -> (sense key, move key)`, drawn ahead for `steps` steps."""

    def split(key, _):
        key, key_sense, key_move = jax.random.split(key, 3)
        return key, (key_sense, key_move)

    _, (sense_keys, move_keys) = jax.lax.scan(split, key, length=steps)
    return lambda t: (sense_keys[t], move_keys[t])


def folded_keys(key: jax.Array) -> Callable:
    """Step keys `t -> split(fold_in(key, t))`: `(sense key, move key)`."""
    return lambda t: tuple(jax.random.split(jax.random.fold_in(key, t)))


def rollout(
    env,
    env_params,
    env_state,
    policy: Policy,
    policy_state,
    keys_at: Callable,
    track: Track,
    stats,
    goes_on,
    max_steps: int,
):
    """Drive `env` from `env_state` while `goes_on`, for at most `max_steps` steps.

    Step `t`: the robot senses (`env.observe` with the first of `keys_at(t)`), the policy
    chooses the command it executes now, the robot moves (`env.transition` with the
    second key) and `track` folds the step into `stats` and says whether the drive goes
    on. Returns `(stats, steps, env_state, policy_state)`.
    """

    def cond(carry):
        t, *_, goes_on = carry
        return goes_on & (t < max_steps)

    def body(carry):
        t, state, p_state, stats, _ = carry
        key_sense, key_move = keys_at(t)
        obs = env.observe(key_sense, state, None, env_params)
        command, p_state = policy(p_state, t, obs, state)
        state, info = env.transition(key_move, state, command, env_params)
        stats, goes_on = track(stats, t, state, info)
        return t + 1, state, p_state, stats, goes_on

    init = (jnp.int32(0), env_state, policy_state, stats, jnp.asarray(goes_on, bool))
    steps, env_state, policy_state, stats, _ = jax.lax.while_loop(cond, body, init)
    return stats, steps, env_state, policy_state


def predictive_policy(
    net, env, env_params, sensor: Callable, lookahead: int, first_command, after_sensing=False
):
    """Predictive control with network `net` in `env`: it sees `x_t = (sensor(obs),
    env.motor(state, c))`, its command part the last `env.num_actions` values.

    By default `c` is the command executed from here, predicted at step `t - 1` (the
    teacher's `first_command` at the start). With `after_sensing`, `c` is the last
    command executed (zero at the start) and the command predicted at step `t` is
    executed at once. Returns `(policy, policy_state)` for `rollout`.
    """
    n_in, _, horizon = elman.shapes(net)
    if not 1 <= lookahead <= horizon:
        raise ValueError(f"lookahead {lookahead} must be in 1..{horizon}")
    n_commands = env.num_actions
    commands_of_x = slice(n_in - n_commands, None)
    first_command = jnp.asarray(first_command, jnp.int32)

    def policy(p_state, t, obs, state):
        h_prev, pending, command = p_state
        motor = env.motor(state, command, env_params)
        if after_sensing:
            motor = jnp.where(t == 0, 0.0, motor)
        hidden = elman.hidden_step(net, jnp.concatenate([sensor(obs), motor]), h_prev)
        predicted = elman.some_predictions(net, hidden, lookahead, commands_of_x)
        pending = shift_and_add(pending, predicted)
        next_command = jnp.argmax(pending[0]).astype(jnp.int32)
        if after_sensing:  # executed now; the first command is the teacher's
            command = next_command = jnp.where(t == 0, first_command, next_command)
        return command, (hidden, pending, next_command)

    pending = jnp.zeros((lookahead, n_commands), jnp.float32)
    return policy, (jnp.zeros_like(net["b_hidden"]), pending, first_command)


def recording(
    policy: Policy, policy_state, env, env_params, env_state, sensor: Callable, n_in, rows: int
):
    """`policy` that also writes the log of its drive, laid out as a teacher's log: row
    `t` is `(sensor(obs_t), the motor code of the command executed from step t)`, and the
    environment state it was sensed in (`env_state`'s structure, one row per step).
    Returns `(policy, policy_state)`; the final policy state's second and third entries
    are the log `[rows, n_in]` and the states, zero past the steps driven."""

    def recorded(p_state, t, obs, state):
        inner, log, states = p_state
        command, inner = policy(inner, t, obs, state)
        row = jnp.concatenate([sensor(obs), env.motor(state, command, env_params)])
        states = jax.tree.map(lambda rows_, s: rows_.at[t].set(s), states, state)
        return command, (inner, log.at[t].set(row), states)

    states = jax.tree.map(
        lambda s: jnp.zeros((rows, *jnp.shape(s)), jnp.asarray(s).dtype), env_state
    )
    return recorded, (policy_state, jnp.zeros((rows, n_in), jnp.float32), states)


def replay_policy(commands, length, stop):
    """Open-loop replay of logged `commands [T]` (int), the command `stop` after the first
    `length`. Returns `(policy, policy_state)` for `rollout`."""
    commands = jnp.asarray(commands, jnp.int32)

    def policy(p_state, t, obs, state):
        logged = commands[jnp.minimum(t, commands.shape[0] - 1)]
        return jnp.where(t < length, logged, stop).astype(jnp.int32), p_state

    return policy, jnp.int32(0)
