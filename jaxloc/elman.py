"""Elman anticipation network and its faithful online training rule (SPEC.md §1).

    hidden = sigmoid(x_t @ w_in + h_{t-1} @ w_ctx + b_hidden)
    out    = sigmoid(hidden @ w_out + b_out).reshape(horizon, n_in)

`out[j - 1]` predicts `x_{t+j}`. The context `h_{t-1}` is zero at the start of a log
and is treated as an input: no gradient flows through time.

Padding: logs are `[T_max, n_in]` with a `length`; steps past it never train. Models
may be padded too (`pad_params`): `active_hidden` / `active_horizon` switch the extra
units off so a padded model computes exactly what the small one does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Params = dict[str, jax.Array]


def init_params(key: jax.Array, n_in: int, n_hidden: int, horizon: int) -> Params:
    """Weights U(-0.1, 0.1) [ours], biases zero."""
    k_in, k_ctx, k_out = jax.random.split(key, 3)
    n_out = horizon * n_in

    def uniform(k, shape):
        return jax.random.uniform(k, shape, jnp.float32, -0.1, 0.1)

    return {
        "w_in": uniform(k_in, (n_in, n_hidden)),
        "w_ctx": uniform(k_ctx, (n_hidden, n_hidden)),
        "b_hidden": jnp.zeros((n_hidden,), jnp.float32),
        "w_out": uniform(k_out, (n_hidden, n_out)),
        "b_out": jnp.zeros((n_out,), jnp.float32),
    }


def pad_params(params: Params, n_hidden: int, horizon: int) -> Params:
    """Zero-pad a model to `n_hidden` hidden units and `horizon` predictions."""
    n_in = params["w_in"].shape[0]
    h = params["w_in"].shape[1]
    extra_h = n_hidden - h
    extra_out = horizon * n_in - params["w_out"].shape[1]
    if extra_h < 0 or extra_out < 0:
        raise ValueError("pad_params can only grow a model")
    return {
        "w_in": jnp.pad(params["w_in"], ((0, 0), (0, extra_h))),
        "w_ctx": jnp.pad(params["w_ctx"], ((0, extra_h), (0, extra_h))),
        "b_hidden": jnp.pad(params["b_hidden"], (0, extra_h)),
        "w_out": jnp.pad(params["w_out"], ((0, extra_h), (0, extra_out))),
        "b_out": jnp.pad(params["b_out"], (0, extra_out)),
    }


def shapes(params: Params) -> tuple[int, int, int]:
    """`(n_in, n_hidden, horizon)` of a model."""
    n_in, n_hidden = params["w_in"].shape
    return n_in, n_hidden, params["w_out"].shape[1] // n_in


def _hidden_mask(params: Params, active_hidden) -> jax.Array:
    n_hidden = params["w_in"].shape[1]
    if active_hidden is None:
        return jnp.ones((n_hidden,), jnp.float32)
    return (jnp.arange(n_hidden) < active_hidden).astype(jnp.float32)


def hidden_step(params: Params, x_t: jax.Array, h_prev: jax.Array, hidden_mask=None):
    """The hidden layer of one step: `x_t [n_in]`, `h_prev [H]` -> `hidden [H]`."""
    hidden = jax.nn.sigmoid(x_t @ params["w_in"] + h_prev @ params["w_ctx"] + params["b_hidden"])
    return hidden if hidden_mask is None else hidden * hidden_mask


def forward(params: Params, x_t: jax.Array, h_prev: jax.Array, hidden_mask=None):
    """One step: `x_t [n_in]`, `h_prev [H]` -> `(hidden [H], out [horizon, n_in])`."""
    n_in, _, horizon = shapes(params)
    hidden = hidden_step(params, x_t, h_prev, hidden_mask)
    out = jax.nn.sigmoid(hidden @ params["w_out"] + params["b_out"])
    return hidden, out.reshape(horizon, n_in)


def some_predictions(params: Params, hidden: jax.Array, horizons: int, features: slice):
    """`out[:horizons, features]` of `forward` from its `hidden`, computing only those
    outputs (a controller needs a few of the `horizon * n_in`)."""
    n_in, n_hidden, horizon = shapes(params)
    w_out = params["w_out"].reshape(n_hidden, horizon, n_in)[:, :horizons, features]
    b_out = params["b_out"].reshape(horizon, n_in)[:horizons, features]
    return jax.nn.sigmoid(jnp.einsum("h,hjk->jk", hidden, w_out) + b_out)


def predict_log(params: Params, x: jax.Array, length, active_hidden=None):
    """Run a log `x [T, n_in]` from a zero context.

    Returns `(preds [T, horizon, n_in], hidden [T, H])`, both zero past `length`.
    """
    hidden_mask = _hidden_mask(params, active_hidden)
    steps = jnp.arange(x.shape[0])

    def body(h_prev, inputs):
        x_t, t = inputs
        hidden, out = forward(params, x_t, h_prev, hidden_mask)
        valid = t < length
        return hidden, (jnp.where(valid, out, 0.0), jnp.where(valid, hidden, 0.0))

    h0 = jnp.zeros_like(params["b_hidden"])
    _, (preds, hidden) = jax.lax.scan(body, h0, (x, steps))
    return preds, hidden


def targets_and_mask(x: jax.Array, length, horizon: int, active_horizon=None):
    """Targets `[T, horizon, n_in]` (`x_{t+j}`) and mask `[T, horizon]` of those that exist."""
    t_max = x.shape[0]
    index = jnp.arange(t_max)[:, None] + jnp.arange(1, horizon + 1)[None, :]
    mask = index < length
    if active_horizon is not None:
        mask = mask & (jnp.arange(horizon)[None, :] < active_horizon)
    targets = x[jnp.minimum(index, t_max - 1)]
    return targets, mask.astype(x.dtype)


def step_gradient(params: Params, x_t, h_prev, target, mask, hidden_mask):
    """Hand-written backprop of one step's loss `0.5 * sum mask * (out - target)^2`.

    Returns `(grads, hidden, loss)`; the context `h_prev` is a constant input.
    """
    n_in, _, horizon = shapes(params)
    hidden, out = forward(params, x_t, h_prev, hidden_mask)
    err = (out - target) * mask[:, None]
    loss = 0.5 * jnp.sum(err * err)
    delta_out = (err * out * (1.0 - out)).reshape(horizon * n_in)
    delta_hidden = (params["w_out"] @ delta_out) * hidden * (1.0 - hidden) * hidden_mask
    grads = {
        "w_in": jnp.outer(x_t, delta_hidden),
        "w_ctx": jnp.outer(h_prev, delta_hidden),
        "b_hidden": delta_hidden,
        "w_out": jnp.outer(hidden, delta_out),
        "b_out": delta_out,
    }
    return grads, hidden, loss


HIDDEN_LAYER = ("w_in", "w_ctx", "b_hidden")


def momentum_update(params: Params, velocity: Params, grads: Params, on, lr, momentum):
    """The faithful update `v = -lr * g + momentum * v; w = w + v` of the parameters named
    in `grads` (all or some of them). With `on = 0` it changes nothing (momentum 1, update
    0: the gradient of a step without targets is exactly 0). Returns `(params, velocity)`."""
    step_momentum = momentum * on + (1.0 - on)
    params, velocity = dict(params), dict(velocity)
    for name, grad in grads.items():
        velocity[name] = step_momentum * velocity[name] - lr * grad
        params[name] = params[name] + on * velocity[name]
    return params, velocity


def train_pass(
    params: Params,
    velocity: Params,
    x: jax.Array,
    length,
    lr=1e-3,
    momentum=0.5,
    active_hidden=None,
    active_horizon=None,
    steps=None,
):
    """One TRAINANTICIPATION pass over a log (SPEC §1).

    At every step with at least one target: forward from the context, backprop the masked
    multi-step loss, and update, `v = -lr * g + momentum * v; w = w + v`, before the next
    step. Steps with no target (the last step, padding) change nothing. Returns
    `(params, velocity, loss)`, `loss` the mean per-step loss over the steps that trained.

    The loop runs `length - 1` steps, or `steps` (at least `length - 1`) when given. Give
    `steps` when this pass is vmapped over logs of different lengths: pass one bound for
    the whole batch (the data's longest log - 1, not batched). A batched trip count makes
    the vmapped loop select between old and new values of every weight at every step, and
    XLA then copies weights and velocities each step (`benchmarks/profile.py`). Past
    `length - 1` the step is switched off arithmetically (momentum 1, update 0), which
    leaves every value bit for bit unchanged.

    The output layer's update of a step runs at the start of the next loop iteration (the
    last one after the loop), from the `delta_out` the loop carries; the step's hidden
    layer is the next one's context. It is the same arithmetic (bit for bit the same
    result with a shared trip count). Done within the step, XLA fused the making of
    `delta_out` (the targets' dynamic slice included) into the `H x horizon * n_in` outer
    product, redoing it for every weight, and the update had to wait for the backward
    pass's read of `w_out` (for 80 hidden x 80 sonar steps, 10 vmapped on one device,
    38-39 against 21-23 us per step; `benchmarks/profile.py`).
    """
    _, _, horizon = shapes(params)
    targets, mask = targets_and_mask(x, length, horizon, active_horizon)
    hidden_mask = _hidden_mask(params, active_hidden)
    n_updates = jnp.maximum(jnp.asarray(length) - 1, 0)

    def output_update(params, velocity, hidden, delta_out, on):
        grads = {"w_out": jnp.outer(hidden, delta_out), "b_out": delta_out}
        return momentum_update(params, velocity, grads, on, lr, momentum)

    def body(t, carry):
        params, velocity, h_prev, loss_sum, delta_out, on_prev = carry
        params, velocity = output_update(params, velocity, h_prev, delta_out, on_prev)
        grads, hidden, loss = step_gradient(params, x[t], h_prev, targets[t], mask[t], hidden_mask)
        # Past the log (no target) the gradient is exactly 0: keep v, add nothing to w.
        on = (t < n_updates).astype(jnp.float32)
        params, velocity = momentum_update(params, velocity,
                                           {name: grads[name] for name in HIDDEN_LAYER},
                                           on, lr, momentum)
        # grads["w_out"] goes unused (XLA drops it): the next iteration rebuilds it from
        # delta_out, which is grads["b_out"].
        return params, velocity, hidden, loss_sum + loss, grads["b_out"], on

    init = (params, velocity, jnp.zeros_like(params["b_hidden"]), jnp.float32(0.0),
            jnp.zeros_like(params["b_out"]), jnp.float32(0.0))
    trips = n_updates if steps is None else steps
    params, velocity, hidden, loss_sum, delta_out, on = jax.lax.fori_loop(0, trips, body, init)
    params, velocity = output_update(params, velocity, hidden, delta_out, on)
    return params, velocity, loss_sum / jnp.maximum(n_updates, 1)


def train_passes(
    params: Params,
    velocity: Params,
    logs_x: jax.Array,
    logs_len,
    passes: int,
    first_pass=0,
    n_logs=None,
    lr=1e-3,
    momentum=0.5,
    active_hidden=None,
    active_horizon=None,
    steps=None,
):
    """`passes` calls of `train_pass`, cycling through the logs `logs_x [L, T, d]`:
    pass number `p` (counted on from `first_pass`) trains on log `p mod n_logs`
    (`n_logs` defaults to `L`; it may be traced), each with `steps` (see `train_pass`).
    Returns `(params, velocity, losses [passes])`."""
    n_logs = logs_x.shape[0] if n_logs is None else n_logs

    def one_pass(carry, p):
        params, velocity = carry
        log = p % n_logs
        params, velocity, loss = train_pass(params, velocity, logs_x[log], logs_len[log],
                                            lr=lr, momentum=momentum,
                                            active_hidden=active_hidden,
                                            active_horizon=active_horizon, steps=steps)
        return (params, velocity), loss

    (params, velocity), losses = jax.lax.scan(one_pass, (params, velocity),
                                              first_pass + jnp.arange(passes))
    return params, velocity, losses


def zeros_like(params: Params) -> Params:
    """Zero velocity with the structure of `params`."""
    return jax.tree.map(jnp.zeros_like, params)
