"""Abstraction network (protocol §4): an autoencoder `n_in -> n_code (sigmoid) -> n_in
(linear)` trained online, one update per sample, on a log's sonar readings. Its code is
the sensor part `r_t` of the sonar sensorimotor vector.

    code = sigmoid(r @ w_enc + b_enc);  recon = code @ w_dec + b_dec
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Params = dict[str, jax.Array]


def init_params(key: jax.Array, n_in: int, n_code: int) -> Params:
    """Weights U(-0.1, 0.1), biases zero [ours, as for the anticipation networks]."""
    k_enc, k_dec = jax.random.split(key)
    return {
        "w_enc": jax.random.uniform(k_enc, (n_in, n_code), jnp.float32, -0.1, 0.1),
        "b_enc": jnp.zeros((n_code,), jnp.float32),
        "w_dec": jax.random.uniform(k_dec, (n_code, n_in), jnp.float32, -0.1, 0.1),
        "b_dec": jnp.zeros((n_in,), jnp.float32),
    }


def encode(params: Params, r: jax.Array) -> jax.Array:
    """`r [n_in]` -> code `[n_code]` (vmap for a batch)."""
    return jax.nn.sigmoid(r @ params["w_enc"] + params["b_enc"])


def reconstruct(params: Params, r: jax.Array) -> jax.Array:
    return encode(params, r) @ params["w_dec"] + params["b_dec"]


def sample_loss(params: Params, r: jax.Array) -> jax.Array:
    """Half the summed squared reconstruction error of one sample `r [n_in]`."""
    return 0.5 * jnp.sum((reconstruct(params, r) - r) ** 2)


def log_error(params: Params, readings: jax.Array, length) -> jax.Array:
    """Mean per-sample loss over the first `length` rows of `readings [T, n_in]`."""
    losses = jax.vmap(lambda r: sample_loss(params, r))(readings)
    mask = jnp.arange(readings.shape[0]) < length
    return jnp.sum(jnp.where(mask, losses, 0.0)) / jnp.maximum(length, 1)


def train_pass(
    params: Params, velocity: Params, readings: jax.Array, length, lr=1e-4, momentum=0.5
):
    """One pass over the log, updating after every sample:
    `v = momentum * v - lr * grad; w = w + v`. Returns `(params, velocity)`."""

    def body(t, carry):
        params, velocity = carry
        grads = jax.grad(sample_loss)(params, readings[t])
        velocity = jax.tree.map(lambda v, g: momentum * v - lr * g, velocity, grads)
        return jax.tree.map(jnp.add, params, velocity), velocity

    return jax.lax.fori_loop(0, jnp.asarray(length), body, (params, velocity))
