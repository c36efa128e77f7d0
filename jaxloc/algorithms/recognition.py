"""Which path am I on? Recognition by a bank of anticipation networks, one per path.

Along a drive, every network of the bank predicts the drive's sensorimotor stream; the one
whose online prediction error (protocol §1) has stayed lowest over the last `window` steps
names the path. Everything here is pure and jittable. A score matrix `[K, T]` (lower is
better, one row per candidate path) is turned into a per-step winner and margin by
`winner_and_margin`; `recognize` scores by the bank's online errors, and
`nearest_window_scores` is the baseline that scores by the raw sensorimotor window's
distance to the nearest window of each path's reference logs. `Recognizer` gives
`recognize`'s answers one reading at a time, for a robot that is driving.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxloc.algorithms import metrics
from jaxloc.models import elman


def window_means(values, length, window):
    """Mean of `values [..., T]` over the last `window` steps up to each step (fewer at the
    start); `[..., T]`, zero past `length`."""
    steps = jax.lax.broadcasted_iota(jnp.int32, values.shape, values.ndim - 1)
    total = jnp.cumsum(values, axis=-1)
    earlier = jnp.take_along_axis(total, jnp.maximum(steps - window, 0), axis=-1)
    before = jnp.where(steps >= window, earlier, 0.0)
    means = (total - before) / jnp.minimum(steps + 1, window)
    return jnp.where(steps < length, means, 0.0)


SCORES = ("online", "newest")


def online_errors(bank_params, x, length, score: str = "online"):
    """Per-step error of every network of the bank (params stacked on a leading axis `K`)
    along the log `x [T, n_in]`: `[K, T]`, zero at step 0 and past `length`. `score`
    "online": the online prediction error (protocol §1); "newest": its first term only,
    how far the newest prediction `P[i-1, 0]` misses `x_i` (divided by `n` alike)."""
    if score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, got {score!r}")

    def one(params):
        preds, _ = elman.predict_log(params, x, length)
        if score == "newest":
            return metrics.online_error_terms(preds, x, length, 0)[:, 1]  # all of x_i
        return metrics.online_prediction_error(preds, x, length)

    return jax.vmap(one)(bank_params)


def winner_and_margin(scores, length):
    """Per step, the row of `scores [K, T]` that is lowest (ties go to the lower index) and
    its margin, the second-lowest score minus the lowest. Past `length`: winner -1, margin 0."""
    low_two = -jax.lax.top_k(-scores.T, 2)[0]  # [T, 2], ascending
    valid = jnp.arange(scores.shape[1]) < length
    winner = jnp.where(valid, jnp.argmin(scores, axis=0), -1).astype(jnp.int32)
    margin = jnp.where(valid, low_two[:, 1] - low_two[:, 0], 0.0)
    return winner, margin


def check_bank(bank_params, window) -> None:
    """Refuse a window below 1 step or a bank of fewer than two networks."""
    if not isinstance(window, jax.core.Tracer) and int(window) < 1:
        raise ValueError(f"window must be at least 1 step, got {window}")
    n_networks = jax.tree.leaves(bank_params)[0].shape[0]
    if n_networks < 2:
        raise ValueError(f"a bank needs at least two networks to choose from, got {n_networks}")


def recognize(bank_params, x, length, window, score: str = "online", calibration=None):
    """Recognise the path of the drive `x [T, n_in]` (`length` steps) with a bank of
    networks, one per path (params stacked on a leading axis `K`, at least two).

    Returns `(winner [T], margin [T])`: at each step, the index of the network whose error
    (`online_errors`' `score`) over the last `window` steps (at least 1) is lowest, and
    how much lower it is than the next best. With `calibration [K]`, each network's error
    is divided by it first (e.g. its own mean error on drives of its path). Step 0 has no
    prediction to score (every error is 0, the winner is network 0, margin 0). Past
    `length`: winner -1, margin 0. Raises `ValueError` for a window below 1 or a bank of
    fewer than two networks."""
    check_bank(bank_params, window)
    errors = online_errors(bank_params, x, length, score)
    if calibration is not None:
        errors = errors / jnp.asarray(calibration)[:, None]
    return winner_and_margin(window_means(errors, length, window), length)


class RecognizerState(NamedTuple):
    """What a `Recognizer` carries from one reading to the next."""

    hidden: jax.Array  # [K, H] each network's context
    preds: jax.Array  # [K, horizon, n_in] each network's predictions of the last step
    recent: jax.Array  # [K, window] the last `window` step errors, a ring
    step: jax.Array  # int32: readings seen so far


@struct.dataclass
class Recognizer:
    """`recognize` one reading at a time: `state = r.init()`, then per reading `x_t`
    `state, winner, margin = r.step(state, x_t)`. Along a drive the winners are
    `recognize`'s and the margins equal its to float32 rounding (it sums the window by a
    cumulative sum, this by a ring). Jittable: `jax.jit(Recognizer.step)(r, state, x_t)`.

    `bank_params`: one network per path, stacked on a leading axis `K` (at least two);
    `calibration [K]` as for `recognize`; `window` and `score` are static."""

    bank_params: dict
    calibration: jax.Array | None = None
    window: int = struct.field(pytree_node=False, default=200)
    score: str = struct.field(pytree_node=False, default="online")

    def __post_init__(self):
        check_bank(self.bank_params, self.window)
        if self.score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}, got {self.score!r}")

    def init(self) -> RecognizerState:
        w_out = self.bank_params["w_out"]
        n_networks, n_hidden = self.bank_params["b_hidden"].shape
        n_in = self.bank_params["w_in"].shape[1]
        horizon = w_out.shape[-1] // n_in
        return RecognizerState(
            hidden=jnp.zeros((n_networks, n_hidden), w_out.dtype),
            preds=jnp.zeros((n_networks, horizon, n_in), w_out.dtype),
            recent=jnp.zeros((n_networks, self.window), w_out.dtype),
            step=jnp.zeros((), jnp.int32),
        )

    def step(self, state: RecognizerState, x_t):
        """Take the reading `x_t [n_in]`; `(state, winner, margin)` at this step."""

        def one(params, h_prev, prev_preds):
            hidden, preds = elman.forward(params, x_t, h_prev)
            if self.score == "newest":
                error = jnp.sum((x_t - prev_preds[0]) ** 2) / preds.shape[0]
            else:
                error = metrics.online_step_error(prev_preds, preds, x_t)
            return hidden, preds, error

        hidden, preds, error = jax.vmap(one)(self.bank_params, state.hidden, state.preds)
        error = jnp.where(state.step == 0, 0.0, error)  # no prediction of the first reading
        if self.calibration is not None:
            error = error / jnp.asarray(self.calibration)
        recent = state.recent.at[:, state.step % self.window].set(error)
        means = recent.sum(axis=1) / jnp.minimum(state.step + 1, self.window)
        winner, margin = winner_and_margin(means[:, None], 1)
        state = RecognizerState(hidden, preds, recent, state.step + 1)
        return state, winner[0], margin[0]


def windows(x, window):
    """The sensorimotor window ending at each step of `x [T, d]`, zero rows before the
    start: `[T, window * d]`, oldest row first."""
    padded = jnp.concatenate([jnp.zeros((window - 1, x.shape[1]), x.dtype), x])
    rows = jnp.arange(x.shape[0])[:, None] + jnp.arange(window)[None, :]
    return padded[rows].reshape(x.shape[0], -1)


def nearest_window_scores(reference_x, reference_len, reference_label, n_labels, x, window):
    """Baseline scores `[n_labels, T]`: for each step of `x [T, d]`, the squared distance
    from the window of the last `window` steps to the nearest window (at any step) of the
    reference logs `reference_x [R, T_ref, d]` (`reference_len [R]` steps) of each label
    (`reference_label [R]` in `[0, n_labels)`). `window` is static."""
    query = windows(x, window)  # [T, W*d]
    refs = jax.vmap(lambda r: windows(r, window))(reference_x)  # [R, T_ref, W*d]
    valid = jnp.arange(reference_x.shape[1])[None, :] < reference_len[:, None]  # [R, T_ref]
    sq = (
        jnp.sum(query**2, axis=-1)[:, None, None]
        + jnp.sum(refs**2, axis=-1)[None]
        - 2 * jnp.einsum("tk,rsk->trs", query, refs)
    )
    sq = jnp.where(valid[None], jnp.maximum(sq, 0.0), jnp.inf)  # [T, R, T_ref]
    nearest = sq.min(axis=-1)  # [T, R]
    by_label = reference_label[None, :] == jnp.arange(n_labels)[:, None]  # [K, R]
    return jnp.where(by_label[:, None, :], nearest[None], jnp.inf).min(axis=-1)


def lead_step(winner, length, truth):
    """The first step from which `winner [T]` names `truth` at every step to `length`;
    `length` when the last step's winner is wrong (the right one never keeps the lead)."""
    steps = jnp.arange(winner.shape[0])
    wrong = (winner != truth) & (steps < length)
    last_wrong = jnp.max(jnp.where(wrong, steps, -1))
    return (last_wrong + 1).astype(jnp.int32)
