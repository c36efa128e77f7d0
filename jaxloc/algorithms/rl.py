"""Q-learning whose only reward is the anticipation network's online prediction error
(protocol §3): the robot is rewarded for staying where its predictions come true.

The Q function is an MLP (sigmoid hidden layer, linear outputs) over the agent's state:
the current sensorimotor vector and the anticipation network's hidden layer. One-step
Q-learning updates it online, after every step, with momentum.

State at step `t` [ours]: `(r_t, c_{t-1}, h_{t-1})`, everything known before the action
`a_t` is chosen: the sensed values, the last command (zero at the start) and the
network's context. Choosing `a_t` makes `x_t = (r_t, a_t)`; the network's online error
`e_t` on it gives the reward. An episode cut by the step limit is not a terminal state:
its last update still bootstraps [ours].
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxloc.algorithms import metrics
from jaxloc.models import elman

QParams = dict[str, jax.Array]


@struct.dataclass
class Agent:
    """Q-learning and reward parameters (all traced: one program serves every value)."""

    lr: float = 0.01
    momentum: float = 0.5
    discount: float = 0.9
    epsilon_min: float = 1e-4
    epsilon_max: float = 0.2
    good_below: float = 0.05  # e < good_below: reward `good`
    end_above: float = 0.2  # e > end_above: reward `end_reward` and the episode ends
    good: float = 1.0
    middle: float = 0.0
    end_reward: float = -1.0


def init_q(key: jax.Array, n_in: int, n_hidden: int, n_actions: int) -> QParams:
    """Weights U(-0.1, 0.1), biases zero [ours, as for the anticipation networks]."""
    k1, k2 = jax.random.split(key)
    return {
        "w1": jax.random.uniform(k1, (n_in, n_hidden), jnp.float32, -0.1, 0.1),
        "b1": jnp.zeros((n_hidden,), jnp.float32),
        "w2": jax.random.uniform(k2, (n_hidden, n_actions), jnp.float32, -0.1, 0.1),
        "b2": jnp.zeros((n_actions,), jnp.float32),
    }


def q_values(q: QParams, state: jax.Array) -> jax.Array:
    """`state [n_in]` -> `[n_actions]`."""
    return jax.nn.sigmoid(state @ q["w1"] + q["b1"]) @ q["w2"] + q["b2"]


def q_update(q: QParams, velocity: QParams, state, action, target, lr, momentum):
    """One SGD-with-momentum step on `0.5 * (Q(state)[action] - target)^2`.

    The target is a constant (semi-gradient). Returns `(q, velocity)`."""

    def loss(q):
        return 0.5 * (q_values(q, state)[action] - target) ** 2

    grads = jax.grad(loss)(q)
    velocity = jax.tree.map(lambda v, g: momentum * v - lr * g, velocity, grads)
    return jax.tree.map(jnp.add, q, velocity), velocity


@struct.dataclass
class Replay:
    """The last `size` transitions an agent made, for replayed updates (beyond the
    protocol's online Q-learning; an ablation option): `states [size, n_in]`, `actions`,
    `rewards`, `next_states`, `terminals`, and `added`, how many were ever stored (the
    newest overwrites the oldest)."""

    states: jax.Array
    actions: jax.Array
    rewards: jax.Array
    next_states: jax.Array
    terminals: jax.Array
    added: jax.Array

    @classmethod
    def empty(cls, size: int, n_in: int) -> Replay:
        return cls(
            states=jnp.zeros((size, n_in), jnp.float32),
            actions=jnp.zeros((size,), jnp.int32),
            rewards=jnp.zeros((size,), jnp.float32),
            next_states=jnp.zeros((size, n_in), jnp.float32),
            terminals=jnp.zeros((size,), bool),
            added=jnp.int32(0),
        )

    def add(self, state, action, reward, next_state, terminal, keep=True) -> Replay:
        """The buffer with the transition stored, where `keep` (traced bool) holds; one
        row is written either way, so that a step costs nothing like the buffer's size."""
        i = self.added % self.actions.shape[0]

        def put(rows, value):
            return rows.at[i].set(jnp.where(keep, value, rows[i]))

        return Replay(
            states=put(self.states, state),
            actions=put(self.actions, action),
            rewards=put(self.rewards, reward),
            next_states=put(self.next_states, next_state),
            terminals=put(self.terminals, terminal),
            added=self.added + jnp.asarray(keep, jnp.int32),
        )


def replay_update(q: QParams, velocity: QParams, replay: Replay, key, batch: int, agent):
    """One SGD-with-momentum step on the mean of `0.5 * (Q(s)[a] - target)^2` over
    `batch` transitions drawn uniformly (with replacement) from those stored, each target
    `td_target` of the current `q`. Returns `(q, velocity)`."""
    stored = jnp.minimum(replay.added, replay.actions.shape[0])
    pick = jax.random.randint(key, (batch,), 0, jnp.maximum(stored, 1))
    next_q = jax.vmap(lambda s: q_values(q, s))(replay.next_states[pick])
    targets = jax.vmap(lambda r, nq, end: td_target(r, nq, agent.discount, end))(
        replay.rewards[pick], next_q, replay.terminals[pick]
    )

    def loss(q):
        chosen = jax.vmap(lambda s, a: q_values(q, s)[a])(replay.states[pick], replay.actions[pick])
        return jnp.mean(0.5 * (chosen - targets) ** 2)

    grads = jax.grad(loss)(q)
    velocity = jax.tree.map(lambda v, g: agent.momentum * v - agent.lr * g, velocity, grads)
    return jax.tree.map(jnp.add, q, velocity), velocity


def td_target(reward, next_q_values, discount, terminal):
    """`reward + discount * max_a Q(s', a)`, no bootstrap from a terminal state."""
    return reward + jnp.where(terminal, 0.0, discount * jnp.max(next_q_values))


def prediction_reward(error, agent: Agent):
    """Thresholded online error -> `(reward, ends)`; elementwise. An error exactly at
    `end_above` does not end the episode (protocol §3's `e > 0.2`; §4 ends at `e >= 0.1875`,
    which differs only at that one value)."""
    ends = error > agent.end_above
    reward = jnp.where(
        error < agent.good_below, agent.good, jnp.where(ends, agent.end_reward, agent.middle)
    )
    return reward, ends


def epsilon(step, best, agent: Agent):
    """Exploration rate: `epsilon_min` at the start of an episode, rising log-linearly to
    `epsilon_max` as `step` reaches `best`, the furthest any episode has followed the path
    so far, and capped there [ours]. While no episode has moved along the path (`best` is
    0), the rate is `epsilon_max` from the second step on [ours]."""
    progress = jnp.clip(step / jnp.maximum(best, 1), 0.0, 1.0)
    log_eps = jnp.log(agent.epsilon_min) + progress * (
        jnp.log(agent.epsilon_max) - jnp.log(agent.epsilon_min)
    )
    return jnp.exp(log_eps)


def choose(key, q_vals, eps):
    """Epsilon-greedy action."""
    k_explore, k_action = jax.random.split(key)
    random_action = jax.random.randint(k_action, (), 0, q_vals.shape[0])
    return jnp.where(jax.random.uniform(k_explore) < eps, random_action, jnp.argmax(q_vals))


class Task(NamedTuple):
    """What an episode needs from a world: a gymnax environment of `jaxloc.envs` (its
    `observe`, `transition` and `motor`) with its params, and

    * `sensor(obs) -> r`: the sensor part of `x_t` from an observation;
    * `track(stats, t, old_state, state, info) -> stats`: what the episode reports;
    * `ends(info) -> bool` (optional): a world event of the step that ends the episode as a
      large error does, with reward `agent.end_reward`.
    """

    env: object
    params: object
    sensor: Callable
    track: Callable
    ends: Callable | None = None


def q_episode(
    key,
    q,
    velocity,
    net,
    agent: Agent,
    task: Task,
    env_state,
    stats,
    eps_of,
    learn,
    max_steps: int,
    replay: Replay | None = None,
    replay_batch: int = 0,
    end_on_error=True,
):
    """One Q-learning episode driven by a trained anticipation network `net` (fixed),
    from `env_state`.

    `eps_of(t)` is the exploration rate at step `t`; `learn` (bool) switches Q updates.
    The episode ends on `task.ends`, after `max_steps` steps, and, where `end_on_error`
    (bool, traced or not), when the online error exceeds `agent.end_above`. Without
    `end_on_error` (the thesis' greedy evaluation) the drive goes on past that step, but
    learns only what the ended episode would have learned: that step is a terminal one
    and nothing after it updates Q. Step `t` splits `fold_in(key, t)` into `(choice,
    move, sense)` keys. Returns `(q, velocity, stats, steps, ended_by_error)`, the last
    whether the error crossed the limit.

    With a `replay` buffer, each step that learns also stores its transition and then
    makes one `replay_update` of `replay_batch` stored transitions (drawn with
    `fold_in(fold_in(key, t), 3)`), and the buffer is returned last.
    """
    if replay is not None and replay_batch < 1:
        raise ValueError(f"replay_batch must be >= 1 with a replay buffer, got {replay_batch}")
    env, params = task.env, task.params
    n_in, _, horizon = elman.shapes(net)
    n_motor = jax.eval_shape(env.motor, env_state, jnp.int32(0), params).shape[0]
    n_sensors = n_in - n_motor

    def body(c):
        k_choose, k_move, k_sense = jax.random.split(jax.random.fold_in(key, c["t"]), 3)
        action = choose(k_choose, q_values(c["q"], c["state"]), eps_of(c["t"]))
        x_t = jnp.concatenate([c["state"][:n_sensors], env.motor(c["env"], action, params)])
        hidden, preds = elman.forward(net, x_t, c["h_prev"])
        # e_0 = 0 (protocol §1), so an episode's first step always earns `agent.good`.
        error = jnp.where(c["t"] == 0, 0.0, metrics.online_step_error(c["preds"], preds, x_t))
        reward, ends = prediction_reward(error, agent)

        state, info = env.transition(k_move, c["env"], action, params)
        crossed = ends
        learns = learn & ~c["ended_by_error"]  # nothing is learned past the limit
        stops = ends & end_on_error
        if task.ends is not None:
            event = task.ends(info)
            reward = jnp.where(event, agent.end_reward, reward)
            ends = ends | event
            stops = stops | event
        sensed = task.sensor(env.observe(k_sense, state, action, params))
        next_state = jnp.concatenate([sensed, x_t[n_sensors:], hidden])
        target = td_target(reward, q_values(c["q"], next_state), agent.discount, ends)
        q_new, v_new = q_update(
            c["q"], c["velocity"], c["state"], action, target, agent.lr, agent.momentum
        )
        keep = lambda new, old: jnp.where(learns, new, old)  # noqa: E731
        out = {}
        if replay is not None:
            out["replay"] = c["replay"].add(c["state"], action, reward, next_state, ends, learns)
            k_replay = jax.random.fold_in(jax.random.fold_in(key, c["t"]), 3)
            q_new, v_new = replay_update(q_new, v_new, out["replay"], k_replay, replay_batch, agent)
        t = c["t"] + 1
        return out | {
            "t": t,
            "env": state,
            "state": next_state,
            "h_prev": hidden,
            "preds": preds,
            "q": jax.tree.map(keep, q_new, c["q"]),
            "velocity": jax.tree.map(keep, v_new, c["velocity"]),
            "stats": task.track(c["stats"], c["t"], c["env"], state, info),
            "ended_by_error": c["ended_by_error"] | crossed,
            "done": stops | (t >= max_steps),
        }

    h0 = jnp.zeros_like(net["b_hidden"])
    sensed = task.sensor(
        env.observe(jax.random.fold_in(key, max_steps + 1), env_state, None, params)
    )
    init = {
        "t": jnp.int32(0),
        "env": env_state,
        "state": jnp.concatenate([sensed, jnp.zeros((n_motor,), jnp.float32), h0]),
        "h_prev": h0,
        "preds": jnp.zeros((horizon, n_in), jnp.float32),
        "q": q,
        "velocity": velocity,
        "stats": stats,
        "ended_by_error": jnp.bool_(False),
        "done": jnp.bool_(False),
    }
    if replay is not None:
        init["replay"] = replay
    c = jax.lax.while_loop(lambda c: ~c["done"], body, init)
    out = (c["q"], c["velocity"], c["stats"], c["t"], c["ended_by_error"])
    return out if replay is None else (*out, c["replay"])
