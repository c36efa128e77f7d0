"""The abstraction autoencoder: online updates as specified, and training reduces the error."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.models import autoencoder


def test_train_pass_is_one_momentum_update_per_sample():
    key = jax.random.key(0)
    params = autoencoder.init_params(key, 6, 3)
    readings = jax.random.uniform(jax.random.fold_in(key, 1), (5, 6))
    velocity = jax.tree.map(jnp.zeros_like, params)
    got, got_v = autoencoder.train_pass(params, velocity, readings, 4, lr=0.1, momentum=0.5)
    # Reference: NumPy loop with hand-derived gradients; row 4 is past `length`.
    p = {k: np.asarray(v, np.float64) for k, v in params.items()}
    v = {k: np.zeros_like(a) for k, a in p.items()}
    for r in np.asarray(readings, np.float64)[:4]:
        code = 1 / (1 + np.exp(-(r @ p["w_enc"] + p["b_enc"])))
        err = code @ p["w_dec"] + p["b_dec"] - r
        d_code = (p["w_dec"] @ err) * code * (1 - code)
        grads = {
            "w_dec": np.outer(code, err),
            "b_dec": err,
            "w_enc": np.outer(r, d_code),
            "b_enc": d_code,
        }
        for k in p:
            v[k] = 0.5 * v[k] - 0.1 * grads[k]
            p[k] = p[k] + v[k]
    for k in p:
        np.testing.assert_allclose(got[k], p[k], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(got_v[k], v[k], rtol=1e-4, atol=1e-6)


def test_training_reduces_the_reconstruction_error():
    key = jax.random.key(1)
    # Readings on a 2-d manifold in 16 dimensions, as a sonar ring's readings are.
    latent = jax.random.uniform(jax.random.fold_in(key, 1), (200, 2))
    mixing = jax.random.uniform(jax.random.fold_in(key, 2), (2, 16))
    readings = jnp.clip(latent @ mixing / 2, 0, 1)
    params = autoencoder.init_params(key, 16, 8)

    @jax.jit
    def train(params):
        def one(carry, _):
            return autoencoder.train_pass(*carry, readings, 200, lr=0.01, momentum=0.5), None

        (params, _), _ = jax.lax.scan(
            one, (params, jax.tree.map(jnp.zeros_like, params)), None, length=50
        )
        return params

    before = autoencoder.log_error(params, readings, 200)
    after = autoencoder.log_error(train(params), readings, 200)
    assert after < 0.1 * before
    assert jax.vmap(lambda r: autoencoder.encode(params, r))(readings).shape == (200, 8)
