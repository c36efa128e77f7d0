"""The multilayer perceptrons the learners use: tanh hidden layers, a linear output,
orthogonal weights and zero biases (as PureJaxRL's), as plain pytrees."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Layers = list[dict[str, jax.Array]]


def init(key: jax.Array, sizes: tuple[int, ...], out_scale: float = 1.0) -> Layers:
    """Layers `sizes[0] -> ... -> sizes[-1]`; hidden weights orthogonal with gain
    sqrt(2), the output layer's with gain `out_scale`."""
    keys = jax.random.split(key, len(sizes) - 1)
    layers = []
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        gain = out_scale if i == len(sizes) - 2 else jnp.sqrt(2.0)
        w = orthogonal(k, n_in, n_out, gain)
        layers.append({"w": w, "b": jnp.zeros((n_out,), jnp.float32)})
    return layers


def orthogonal(key: jax.Array, n_in: int, n_out: int, gain=1.0) -> jax.Array:
    """`[n_in, n_out]` with orthonormal columns (or rows, if `n_in < n_out`) times `gain`:
    Gram-Schmidt on a Gaussian matrix, so uniform over such matrices. Written without
    LAPACK because a batched LAPACK QR (`jax.nn.initializers.orthogonal` under `vmap`)
    deadlocks on CPU when several devices run at once."""
    rows, cols = max(n_in, n_out), min(n_in, n_out)
    a = jax.random.normal(key, (rows, cols), jnp.float32)

    def column(q, j):
        v = a[:, j]
        for _ in range(2):  # the second pass restores what rounding lost
            v = v - q @ (q.T @ v)
        return q.at[:, j].set(v / jnp.linalg.norm(v)), None

    q, _ = jax.lax.scan(column, jnp.zeros_like(a), jnp.arange(cols))
    return gain * (q if n_in >= n_out else q.T)


def apply(layers: Layers, x: jax.Array) -> jax.Array:
    """`x [..., sizes[0]]` -> `[..., sizes[-1]]`."""
    for layer in layers[:-1]:
        x = jnp.tanh(_dense(layer, x))
    return _dense(layers[-1], x)


def _dense(layer, x):
    y = x @ layer["w"]
    return y + jnp.broadcast_to(layer["b"], y.shape)
