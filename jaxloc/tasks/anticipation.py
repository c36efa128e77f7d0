"""One step of a fixed anticipation network and the reward it gives (protocol §1, §3).

Shared by the tasks: the network reads `x_t = (r_t, c_t)` and its context `h_{t-1}`, its
online error on `x_t` is thresholded into a reward, and an error above `end_above` ends
the episode, as in `jaxloc.algorithms.rl`'s Q-learning episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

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
