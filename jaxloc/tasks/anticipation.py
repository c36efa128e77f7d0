"""What the tasks share (protocol §1, §3): one step of a fixed anticipation network and
the reward it gives, and `FollowTask`, the environment around them.

The network reads `x_t = (r_t, c_t)` and its context `h_{t-1}`, its online error on
`x_t` is thresholded into a reward, and an error above `end_above` ends the episode, as
in `jaxloc.algorithms.rl`'s Q-learning episode. The ablation `reward_error = "offline"`
thresholds the offline error instead: `x_t` against what the last `n` steps predicted of
it, also known at step `t`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from jaxloc.algorithms import metrics
from jaxloc.models import elman


@struct.dataclass
class Thresholds:
    """The reward of protocol §3 from the online error `e` (traced, so batchable):
    `good` when `e < good_below`; `end_reward` when `e > end_above`, which also ends the
    episode; `middle` otherwise."""

    good_below: float = 0.05
    end_above: float = 0.2
    good: float = 1.0
    middle: float = 0.0
    end_reward: float = -1.0


def thresholded_reward(error: jax.Array, th: Thresholds):
    """`error` -> `(reward, ends)`, elementwise; an error exactly at `end_above` does not
    end the episode (`e > 0.2`)."""
    ends = error > th.end_above
    reward = jnp.where(error < th.good_below, th.good, jnp.where(ends, th.end_reward, th.middle))
    return reward.astype(jnp.float32), ends


def anticipate(net: elman.Params, x_t, h_prev, prev_preds, time):
    """The network's step on `x_t [n_in]` from context `h_prev [H]`, and its online error
    against the previous step's predictions `prev_preds [horizon, n_in]`; `e_0 = 0` at
    `time == 0`. Returns `(hidden [H], preds [horizon, n_in], error [])`."""
    hidden, preds = elman.forward(net, x_t, h_prev)
    error = jnp.where(time == 0, 0.0, metrics.online_step_error(prev_preds, preds, x_t))
    return hidden, preds, error


@struct.dataclass
class Expected:
    """What the steps so far predicted of the coming inputs: `total [horizon, n_in]`, row
    `k` the sum of the predictions of `x_{t+k}` made before step `t`, and `square
    [horizon]`, the sum of their squared norms. Sums, not the predictions themselves, keep
    it `O(horizon)` (the sonar networks predict 80 steps)."""

    total: jax.Array
    square: jax.Array

    @classmethod
    def none(cls, horizon: int, n_in: int) -> Expected:
        return cls(jnp.zeros((horizon, n_in), jnp.float32), jnp.zeros((horizon,), jnp.float32))


def offline_step(expected: Expected, preds, x_t, time):
    """The offline error of step `t`, `sum_{j=1..n, t-j>=0} |x_t - P[t-j, j-1]|^2 / n`,
    from the sums in `expected` (`count |x|^2 - 2 x.total + square`, `count = min(t,
    n)`), and `expected` moved on by a step with `P[t] = preds` added. Returns `(error,
    expected)`."""
    n = preds.shape[0]
    count = jnp.minimum(time, n).astype(jnp.float32)
    sum_sq = count * jnp.sum(x_t * x_t) - 2.0 * jnp.dot(x_t, expected.total[0])
    error = jnp.maximum(sum_sq + expected.square[0], 0.0) / n  # >= 0 despite rounding

    def shift(a):
        return jnp.concatenate([a[1:], jnp.zeros_like(a[:1])])

    moved = Expected(
        total=shift(expected.total) + preds,
        square=shift(expected.square) + jnp.sum(preds * preds, axis=-1),
    )
    return error, moved


REWARD_ERRORS = ("online", "offline")


class FollowTask(environment.Environment):
    """A world's "follow the route you were taught" task: the observation is `(r_t,
    c_{t-1}, h_{t-1})`, everything known before the command is chosen, and an error above
    `thresholds.end_above` terminates the episode. The error is the online one (protocol
    §1), or with `reward_error = "offline"` the offline one.

    What is observed can be ablated: `observe_hidden = False` leaves `h_{t-1}` out (does
    an agent use the network's localisation?), `observe_sensed = False` leaves `r_t` out,
    and `observe_prediction = True` appends the command the network predicted for this
    step (the one-hot part of `P[t-1]`'s prediction of `x_t`, zero at the start).

    A subclass's state has `sensed`, `motor`, `hidden`, `preds`, `expected`, `error` and
    `time`, its params `net` and `thresholds`; it sets `n_actions` and `n_motor` (the motor
    part of `x_t`, whose last `n_actions` values are the one-hot command)."""

    n_actions: int
    n_motor: int

    def __init__(
        self,
        observe_hidden: bool = True,
        reward_error: str = "online",
        observe_sensed: bool = True,
        observe_prediction: bool = False,
    ):
        super().__init__()
        if reward_error not in REWARD_ERRORS:
            raise ValueError(f"reward_error must be one of {REWARD_ERRORS}, got {reward_error!r}")
        self.observe_hidden = observe_hidden
        self.reward_error = reward_error
        self.observe_sensed = observe_sensed
        self.observe_prediction = observe_prediction

    def judge(self, net: elman.Params, x_t, state):
        """The network's step on `x_t` from `state`, and the error the reward comes
        from: `(hidden, preds, expected, error)`. With the online error `expected` stays
        as it is (nothing reads it)."""
        hidden, preds, error = anticipate(net, x_t, state.hidden, state.preds, state.time)
        expected = state.expected
        if self.reward_error == "offline":
            error, expected = offline_step(expected, preds, x_t, state.time)
        return hidden, preds, expected, error

    def _obs(self, state):
        """The observation of `state`, in the order `r_t`, `c_{t-1}`, `h_{t-1}`, the
        predicted command, each part as the task's options say."""
        parts = [state.sensed] if self.observe_sensed else []
        parts.append(state.motor)
        if self.observe_hidden:
            parts.append(state.hidden)
        if self.observe_prediction:
            parts.append(state.preds[0, state.preds.shape[1] - self.n_actions :])
        return jnp.concatenate(parts)

    def observe(self, key, state, action, params):
        """The observation of `state` (the sensing is in the state already)."""
        del key, action, params
        return self._obs(state)

    def demonstrations(self, net: elman.Params, x, length):
        """What the task observes along the teacher's logs `x [L, T, n_in]` (each of
        `length [L]` steps), with the teacher's commands: `(obs [L, T, n_obs], action
        [L, T] int32, valid [L, T] bool)`. The network steps through each log as it does
        in the task, so `obs` is exactly what a policy sees there when it acts as the
        teacher did (`action` is the one-hot part of `x_t`)."""
        _, n_hidden, horizon = elman.shapes(net)
        n_in = x.shape[-1]
        n_sensed = n_in - self.n_motor

        def one_log(x_log):
            def step(carry, x_t):
                hidden, preds, motor = carry
                here = _Observed(sensed=x_t[:n_sensed], motor=motor, hidden=hidden, preds=preds)
                obs = self._obs(here)
                hidden, preds = elman.forward(net, x_t, hidden)
                return (hidden, preds, x_t[n_sensed:]), obs

            init = (
                jnp.zeros((n_hidden,), jnp.float32),
                jnp.zeros((horizon, n_in), jnp.float32),
                jnp.zeros((self.n_motor,), jnp.float32),
            )
            _, obs = jax.lax.scan(step, init, x_log)
            return obs

        obs = jax.vmap(one_log)(x)
        action = jnp.argmax(x[..., n_in - self.n_actions :], axis=-1).astype(jnp.int32)
        valid = jnp.arange(x.shape[1])[None, :] < jnp.asarray(length)[:, None]
        return obs, action, valid

    def is_terminated(self, state, params) -> jax.Array:
        """Whether the last step's error ended the episode."""
        return state.error > params.thresholds.end_above

    @property
    def num_actions(self) -> int:
        return self.n_actions

    def action_space(self, params=None) -> spaces.Discrete:
        del params
        return spaces.Discrete(self.n_actions)

    def observation_space(self, params) -> spaces.Box:
        """The parts `_obs` gives, all in [0, 1]."""
        n_in, n_hidden, _ = elman.shapes(params.net)
        size = (
            (n_in - self.n_motor if self.observe_sensed else 0)
            + self.n_motor
            + (n_hidden if self.observe_hidden else 0)
            + (self.n_actions if self.observe_prediction else 0)
        )
        return spaces.Box(0.0, 1.0, (size,), jnp.float32)


@struct.dataclass
class _Observed:
    """What `FollowTask._obs` reads of a state, for the demonstrations."""

    sensed: jax.Array
    motor: jax.Array
    hidden: jax.Array
    preds: jax.Array
