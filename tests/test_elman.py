"""elman: the faithful online rule against an independent per-step jax.grad formulation."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc.models import elman


def reference_pass(params, velocity, x, length, lr, momentum):
    """protocol §1 written step by step in Python with jax.grad (no shared code but forward)."""
    n_in, _, horizon = elman.shapes(params)

    def loss_fn(p, x_t, h_prev, t):
        hidden, out = elman.forward(p, x_t, h_prev)
        total = 0.0
        for j in range(1, horizon + 1):
            if t + j < length:
                total = total + 0.5 * jnp.sum((out[j - 1] - x[t + j]) ** 2)
        return total, hidden

    h = jnp.zeros_like(params["b_hidden"])
    losses = []
    for t in range(length - 1):
        (loss, hidden), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, x[t], h, t)
        velocity = {k: momentum * velocity[k] - lr * grads[k] for k in params}
        params = {k: params[k] + velocity[k] for k in params}
        h = hidden
        losses.append(loss)
    return params, velocity, float(np.mean(losses))


@pytest.mark.parametrize("n_hidden,horizon,length", [(5, 1, 9), (6, 3, 9), (6, 3, 12), (8, 2, 12)])
def test_train_pass_matches_per_step_grad(n_hidden, horizon, length):
    key = jax.random.key(0)
    x = jax.random.uniform(jax.random.key(1), (12, 4))
    x = x.at[length:].set(0.0)
    params = elman.init_params(key, 4, n_hidden, horizon)
    velocity = jax.tree.map(lambda p: 0.01 * jnp.ones_like(p), params)  # carried momentum
    got_p, got_v, got_loss = elman.train_pass(params, velocity, x, length, lr=0.1, momentum=0.5)
    ref_p, ref_v, ref_loss = reference_pass(params, velocity, x, length, 0.1, 0.5)
    for k in params:
        np.testing.assert_allclose(got_p[k], ref_p[k], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got_v[k], ref_v[k], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got_loss, ref_loss, rtol=1e-5)


def test_train_passes_is_train_pass_over_the_logs_in_turn():
    """`train_passes` keeps the model padded across its passes (`train_pass` pads and unpads
    each one): both give the same weights, velocities and losses."""
    logs = jax.random.uniform(jax.random.key(1), (2, 12, 4))
    lengths = jnp.array([12, 9])
    params = elman.init_params(jax.random.key(0), 4, 6, 3)
    velocity = elman.zeros_like(params)
    got_p, got_v, got_losses = elman.train_passes(params, velocity, logs, lengths, 3, lr=0.1)
    losses = []
    for p in range(3):
        params, velocity, loss = elman.train_pass(
            params, velocity, logs[p % 2], lengths[p % 2], lr=0.1
        )
        losses.append(loss)
    for k in params:
        np.testing.assert_allclose(got_p[k], params[k], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(got_v[k], velocity[k], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got_losses, losses, rtol=1e-6)


def test_step_gradient_is_the_gradient_of_the_masked_loss():
    n_in, n_hidden, horizon = 4, 6, 3
    params = elman.init_params(jax.random.key(0), n_in, n_hidden, horizon)
    x_t = jax.random.uniform(jax.random.key(1), (n_in,))
    h_prev = jax.random.uniform(jax.random.key(2), (n_hidden,))
    target = jax.random.uniform(jax.random.key(3), (horizon, n_in))
    mask = jnp.array([1.0, 1.0, 0.0])  # the last prediction has no target
    hidden_mask = jnp.array([1.0] * 4 + [0.0] * 2)

    def loss_fn(p):
        hidden, out = elman.forward(p, x_t, h_prev, hidden_mask)
        return 0.5 * jnp.sum(mask[:, None] * (out - target) ** 2), hidden

    (want_loss, want_hidden), want = jax.value_and_grad(loss_fn, has_aux=True)(params)
    grads, hidden, loss = elman.step_gradient(params, x_t, h_prev, target, mask, hidden_mask)
    for k in params:
        np.testing.assert_allclose(grads[k], want[k], rtol=1e-5, atol=1e-8, err_msg=k)
    np.testing.assert_allclose(hidden, want_hidden, rtol=1e-6)
    np.testing.assert_allclose(loss, want_loss, rtol=1e-6)
    assert np.all(np.asarray(grads["w_in"])[:, 4:] == 0)  # switched-off units learn nothing


def test_the_hidden_matrix_holds_the_hidden_layer():
    params = elman.init_params(jax.random.key(0), 4, 6, 3)
    params["b_hidden"] = jnp.arange(6.0)
    matrix = elman.hidden_matrix(params)
    assert matrix.shape == (4 + 6 + 1, 6)
    back = elman.hidden_layer_params(matrix, 4)
    assert set(back) == {"w_in", "w_ctx", "b_hidden"}
    for k in back:
        np.testing.assert_array_equal(back[k], params[k])


@pytest.mark.parametrize("batch", [1, 3])
def test_the_step_loop_copies_no_weight_matrix(batch):
    """The update runs in place: the compiled training loop (alone and vmapped) holds no
    copy of a weight or velocity matrix (XLA inserts one when a read of a weight is not
    ordered before its update)."""
    n_in, n_hidden, horizon = 4, 6, 5
    params = jax.vmap(lambda k: elman.init_params(k, n_in, n_hidden, horizon))(
        jax.random.split(jax.random.key(0), batch)
    )
    x = jax.random.uniform(jax.random.key(1), (batch, 30, n_in))
    lengths = jnp.full((batch,), 30)
    train = jax.vmap(lambda p, v, x, n: elman.train_pass(p, v, x, n, steps=29))
    hlo = jax.jit(train).lower(params, elman.zeros_like(params), x, lengths).compile().as_text()
    (body_name,) = re.findall(r"while\(.*?body=%([\w.\-]+)", hlo)
    body = re.search(rf"\n%{re.escape(body_name)} .*?\n\}}", hlo, re.S).group(0)
    copied = re.findall(r"=\s*f32\[([\d,]*)\]\S*\s+copy\(", body)
    # The loop trains the model padded to whole lanes, the hidden layer as one matrix.
    hidden, outputs = (-(-n // elman.LANES) * elman.LANES for n in (n_hidden, horizon * n_in))
    unbatched = {f"{n_in + hidden + 1},{hidden}", f"{hidden},{outputs}"}
    matrices = unbatched | {f"{batch},{m}" for m in unbatched}
    assert not matrices & set(copied), f"weight-sized copies in the step loop: {copied}"
    # Not vacuous: the loop does hold the padded matrices.
    assert all(re.search(rf"f32\[({batch},)?{m}\]", body) for m in unbatched)
