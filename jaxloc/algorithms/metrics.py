"""Offline and online prediction error (protocol §1) with masks for padded logs.

`preds[t, j - 1]` is the prediction made at step `t` of `x_{t+j}`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _step_mask(x, length):
    return (jnp.arange(x.shape[0]) < length).astype(x.dtype)


def offline_error_terms(preds, x, length, horizon=None):
    """`|x_i - P[i-j, j-1]|^2` for each horizon `j` (zero where that prediction does not
    exist); `[T, n_pred]`, zero past `length`. `offline_prediction_error` is their sum / n."""
    t_max, n_pred, _ = preds.shape
    n = n_pred if horizon is None else horizon
    i = jnp.arange(t_max)[:, None]
    j = jnp.arange(1, n_pred + 1)[None, :]
    made_at = i - j
    exists = (made_at >= 0) & (j <= n)
    earlier = preds[jnp.maximum(made_at, 0), j - 1]  # [T, n_pred, n_in]: P[i-j, j-1]
    sq = jnp.sum((x[:, None, :] - earlier) ** 2, axis=-1)
    return jnp.where(exists, sq, 0.0) * _step_mask(x, length)[:, None]


def offline_prediction_error(preds, x, length, horizon=None):
    """`e_i = sum_{j=1..n, i-j>=0} |x_i - P[i-j, j-1]|^2 / n`; `[T]`, zero past `length`.

    `horizon` is the true `n` of a model padded to more predictions (default: all).
    """
    n = preds.shape[1] if horizon is None else horizon
    return jnp.sum(offline_error_terms(preds, x, length, horizon), axis=1) / n


def online_step_error(prev_preds, preds, x_t, horizon=None):
    """Online error of one step `i >= 1` from `P[i-1]`, `P[i]` (`[n_pred, n_in]`) and `x_i`:
    `(|x_i - P[i-1,0]|^2 + sum_{j=1..n-1} |P[i,j-1] - P[i-1,j]|^2) / n`."""
    n_pred = preds.shape[0]
    n = n_pred if horizon is None else horizon
    newest = jnp.sum((x_t - prev_preds[0]) ** 2)
    if n_pred > 1:
        changed = jnp.sum((preds[:-1] - prev_preds[1:]) ** 2, axis=-1)  # [n_pred - 1]
        newest = newest + jnp.sum(jnp.where(jnp.arange(1, n_pred) <= n - 1, changed, 0.0))
    return newest / n


def online_prediction_error(preds, x, length, horizon=None):
    """`e_0 = 0`, `e_i = (|x_i - P[i-1,0]|^2 + sum_{j=1..n-1} |P[i,j-1] - P[i-1,j]|^2) / n`.

    Needs only what the robot knows at step `i`. `[T]`, zero past `length`.
    """
    prev = jnp.concatenate([jnp.zeros_like(preds[:1]), preds[:-1]])  # P[i-1]
    errors = jax.vmap(lambda p, q, x_t: online_step_error(p, q, x_t, horizon))(prev, preds, x)
    first = jnp.arange(x.shape[0]) == 0
    return jnp.where(first, 0.0, errors) * _step_mask(x, length)


def online_error_terms(preds, x, length, n_sensors: int, horizon=None):
    """The three parts of `online_prediction_error`, `[T, 3]`: how far the newest
    prediction `P[i-1, 0]` misses the sensor part `x_i[:n_sensors]` and the motor part,
    and how much the older predictions changed, `sum_{j=1..n-1} |P[i,j-1] - P[i-1,j]|^2`;
    each divided by `n`, zero at step 0 and past `length`. They sum to
    `online_prediction_error(preds, x, length, horizon)`."""
    n_pred = preds.shape[1]
    n = n_pred if horizon is None else horizon
    prev = jnp.concatenate([jnp.zeros_like(preds[:1]), preds[:-1]])  # P[i-1]
    miss = (x - prev[:, 0]) ** 2
    changed = jnp.sum((preds[:, :-1] - prev[:, 1:]) ** 2, axis=-1)  # [T, n_pred - 1]
    changed = jnp.where(jnp.arange(1, n_pred)[None, :] <= n - 1, changed, 0.0).sum(axis=1)
    terms = jnp.stack(
        [miss[:, :n_sensors].sum(axis=1), miss[:, n_sensors:].sum(axis=1), changed], axis=1
    )
    first = (jnp.arange(x.shape[0]) == 0)[:, None]
    return jnp.where(first, 0.0, terms / n) * _step_mask(x, length)[:, None]


def masked_mean(values, length):
    """Mean of `values [T]` over the first `length` steps."""
    total = jnp.sum(values * _step_mask(values, length))
    return total / jnp.maximum(length, 1)
