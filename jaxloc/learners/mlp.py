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
        w = jax.nn.initializers.orthogonal(gain)(k, (n_in, n_out), jnp.float32)
        layers.append({"w": w, "b": jnp.zeros((n_out,), jnp.float32)})
    return layers


def apply(layers: Layers, x: jax.Array) -> jax.Array:
    """`x [..., sizes[0]]` -> `[..., sizes[-1]]`."""
    for layer in layers[:-1]:
        x = jnp.tanh(_dense(layer, x))
    return _dense(layers[-1], x)


def _dense(layer, x):
    y = x @ layer["w"]
    return y + jnp.broadcast_to(layer["b"], y.shape)
