"""Q-learning whose only reward is the anticipation network's online prediction error
(SPEC.md §3): the robot is rewarded for staying where its predictions come true.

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

import jax
import jax.numpy as jnp
from flax import struct

from jaxloc import elman, metrics
from jaxloc.envs import grid_world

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


def td_target(reward, next_q_values, discount, terminal):
    """`reward + discount * max_a Q(s', a)`, no bootstrap from a terminal state."""
    return reward + jnp.where(terminal, 0.0, discount * jnp.max(next_q_values))


def prediction_reward(error, agent: Agent):
    """Thresholded online error -> `(reward, ends)`; elementwise."""
    ends = error > agent.end_above
    reward = jnp.where(error < agent.good_below, agent.good,
                       jnp.where(ends, agent.end_reward, agent.middle))
    return reward, ends


def epsilon(step, best, agent: Agent):
    """Exploration rate: `epsilon_min` at the start of an episode, rising log-linearly to
    `epsilon_max` as `step` reaches `best`, the furthest any episode has followed the path
    so far, and capped there [ours]."""
    progress = jnp.clip(step / jnp.maximum(best, 1), 0.0, 1.0)
    log_eps = (jnp.log(agent.epsilon_min)
               + progress * (jnp.log(agent.epsilon_max) - jnp.log(agent.epsilon_min)))
    return jnp.exp(log_eps)


def choose(key, q_vals, eps):
    """Epsilon-greedy action."""
    k_explore, k_action = jax.random.split(key)
    random_action = jax.random.randint(k_action, (), 0, q_vals.shape[0])
    return jnp.where(jax.random.uniform(k_explore) < eps, random_action, jnp.argmax(q_vals))


def grid_episode(key, q, velocity, net, world, path, gp: grid_world.GridWorldParams,
                 agent: Agent, best, explore, learn, max_steps: int):
    """One episode from the path's first cell in the grid world.

    `net` is a trained anticipation network (fixed); `explore` / `learn` (bools) switch
    exploration and Q updates. The episode ends when the online error exceeds
    `agent.end_above` or after `max_steps` steps, not on leaving or finishing the path.

    Returns `(q, velocity, stats)`: `stats` holds `distance` (furthest path index reached
    while the robot never left the one-cell band around the path), `completed` (the last
    cell reached so), `moved` (cells moved) and `steps`.
    """
    n_in, _, horizon = elman.shapes(net)
    path = jnp.asarray(path, jnp.int32)
    last = path.shape[0] - 1
    path_index = jnp.arange(last + 1)

    def cond(carry):
        return ~carry["done"]

    def body(c):
        key_step = jax.random.fold_in(key, c["t"])
        k_choose, k_move, k_sense = jax.random.split(key_step, 3)
        q_now = q_values(c["q"], c["state"])
        eps = jnp.where(explore, epsilon(c["t"], best, agent), 0.0)
        action = choose(k_choose, q_now, eps)
        command = jax.nn.one_hot(action, grid_world.N_ACTIONS)
        x_t = jnp.concatenate([c["state"][:grid_world.N_SENSORS], command])
        hidden, preds = elman.forward(net, x_t, c["h_prev"])
        error = jnp.where(c["t"] == 0, 0.0, metrics.online_step_error(c["preds"], preds, x_t))
        reward, ends = prediction_reward(error, agent)

        pos = grid_world.move(k_move, c["pos"], action, gp)
        next_state = jnp.concatenate([grid_world.sense(k_sense, world, pos, gp), command,
                                      hidden])
        target = td_target(reward, q_values(c["q"], next_state), agent.discount, ends)
        q_new, v_new = q_update(c["q"], c["velocity"], c["state"], action, target,
                                   agent.lr, agent.momentum)
        q_next = jax.tree.map(lambda a, b: jnp.where(learn, a, b), q_new, c["q"])
        v_next = jax.tree.map(lambda a, b: jnp.where(learn, a, b), v_new, c["velocity"])

        on_band = jnp.any(jnp.max(jnp.abs(path - pos[None, :]), axis=-1) <= 1)
        following = c["following"] & on_band
        here = jnp.max(jnp.where(jnp.all(path == pos[None, :], axis=-1), path_index, -1))
        distance = jnp.where(following, jnp.maximum(c["distance"], here), c["distance"])
        t = c["t"] + 1
        return {"t": t, "pos": pos, "state": next_state, "h_prev": hidden, "preds": preds,
                "q": q_next, "velocity": v_next, "following": following, "distance": distance,
                "moved": c["moved"] + jnp.any(pos != c["pos"]).astype(jnp.int32),
                "done": ends | (t >= max_steps)}

    k0 = jax.random.fold_in(key, max_steps + 1)
    start = path[0]
    first_state = jnp.concatenate([grid_world.sense(k0, world, start, gp),
                                   jnp.zeros((grid_world.N_ACTIONS,), jnp.float32),
                                   jnp.zeros_like(net["b_hidden"])])
    init = {"t": jnp.int32(0), "pos": start, "state": first_state,
            "h_prev": jnp.zeros_like(net["b_hidden"]),
            "preds": jnp.zeros((horizon, n_in), jnp.float32), "q": q, "velocity": velocity,
            "following": jnp.bool_(True), "distance": jnp.int32(0), "moved": jnp.int32(0),
            "done": jnp.bool_(False)}
    c = jax.lax.while_loop(cond, body, init)
    stats = {"distance": c["distance"], "completed": c["distance"] == last,
             "moved": c["moved"], "steps": c["t"]}
    return c["q"], c["velocity"], stats
