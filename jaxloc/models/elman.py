"""Elman anticipation network and its faithful online training rule (protocol §1).

    hidden = sigmoid(x_t @ w_in + h_{t-1} @ w_ctx + b_hidden)
    out    = sigmoid(hidden @ w_out + b_out).reshape(horizon, n_in)

`out[j - 1]` predicts `x_{t+j}`. The context `h_{t-1}` is zero at the start of a log
and is treated as an input: no gradient flows through time.

Padding: logs are `[T_max, n_in]` with a `length`; steps past it never train and
predict zeros, so a new length does not recompile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Params = dict[str, jax.Array]


BIAS_INITS = ("zero", "uniform")


def init_params(
    key: jax.Array, n_in: int, n_hidden: int, horizon: int, bias_init: str = "zero"
) -> Params:
    """Weights U(-0.1, 0.1) [ours]; biases zero, or U(-0.1, 0.1) with `bias_init="uniform"`
    (the toolkits of the thesis' time, protocol §4). The weights do not depend on
    `bias_init`: the biases draw from keys of their own."""
    if bias_init not in BIAS_INITS:
        raise ValueError(f"bias_init must be one of {BIAS_INITS}, got {bias_init!r}")
    k_in, k_ctx, k_out = jax.random.split(key, 3)
    n_out = horizon * n_in

    def uniform(k, shape):
        return jax.random.uniform(k, shape, jnp.float32, -0.1, 0.1)

    def bias(i, size):
        if bias_init == "zero":
            return jnp.zeros((size,), jnp.float32)
        return uniform(jax.random.fold_in(key, i), (size,))

    return {
        "w_in": uniform(k_in, (n_in, n_hidden)),
        "w_ctx": uniform(k_ctx, (n_hidden, n_hidden)),
        "b_hidden": bias(1, n_hidden),
        "w_out": uniform(k_out, (n_hidden, n_out)),
        "b_out": bias(2, n_out),
    }


def zero_padded(params: Params, n_hidden: int, horizon: int) -> Params:
    """The model zero-padded to `n_hidden` hidden units and `horizon` predictions."""
    n_in = params["w_in"].shape[0]
    h = params["w_in"].shape[1]
    extra_h = n_hidden - h
    extra_out = horizon * n_in - params["w_out"].shape[1]
    if extra_h < 0 or extra_out < 0:
        raise ValueError("padding can only grow a model")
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


def _hidden_mask(n_hidden: int, active_hidden, width: int | None = None) -> jax.Array:
    """The mask of a hidden layer of `width` units (default `n_hidden`, more when padded):
    the first `active_hidden` (default `n_hidden`) on."""
    active = n_hidden if active_hidden is None else active_hidden
    return (jnp.arange(width or n_hidden) < active).astype(jnp.float32)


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


def predict_log(params: Params, x: jax.Array, length):
    """Run a log `x [T, n_in]` from a zero context.

    Returns `(preds [T, horizon, n_in], hidden [T, H])`, both zero past `length`.
    """
    steps = jnp.arange(x.shape[0])

    def body(h_prev, inputs):
        x_t, t = inputs
        hidden, out = forward(params, x_t, h_prev)
        valid = t < length
        return hidden, (jnp.where(valid, out, 0.0), jnp.where(valid, hidden, 0.0))

    h0 = jnp.zeros_like(params["b_hidden"])
    _, (preds, hidden) = jax.lax.scan(body, h0, (x, steps))
    return preds, hidden


def targets_and_mask(x: jax.Array, length, horizon: int, active_horizon=None):
    """Targets `[T, horizon, n_in]` (`x_{t+j}`) and mask `[T, horizon]` of those that exist
    (and, with `active_horizon`, belong to the first `active_horizon` predictions)."""
    t_max = x.shape[0]
    index = jnp.arange(t_max)[:, None] + jnp.arange(1, horizon + 1)[None, :]
    mask = index < length
    if active_horizon is not None:
        mask = mask & (jnp.arange(horizon)[None, :] < active_horizon)
    targets = x[jnp.minimum(index, t_max - 1)]
    return targets, mask.astype(x.dtype)


def hidden_matrix(params: Params) -> jax.Array:
    """The hidden layer as one matrix `[n_in + H + 1, H]`, rows `w_in`, `w_ctx` and
    `b_hidden`: `[x_t, h_prev, 1] @ it` is the hidden layer's input sum."""
    return jnp.concatenate([params["w_in"], params["w_ctx"], params["b_hidden"][None]])


def hidden_layer_params(matrix: jax.Array, n_in: int) -> Params:
    """`w_in`, `w_ctx` and `b_hidden` from `hidden_matrix`'s matrix."""
    return {"w_in": matrix[:n_in], "w_ctx": matrix[n_in:-1], "b_hidden": matrix[-1]}


def _step_input(x_t: jax.Array, h_prev: jax.Array) -> jax.Array:
    """`z = [x_t, h_prev, 1]`, the input of `hidden_matrix`."""
    return jnp.concatenate([x_t, h_prev, jnp.ones((1,), x_t.dtype)])


def _step_deltas(w_hidden, w_out, b_out, z, target, mask, hidden_mask, derivative_offset=0.0):
    """Forward and hand-written backprop of one step's loss `0.5 * sum mask * (out -
    target)^2`, the hidden layer as `hidden_matrix` with input `z = _step_input(x_t,
    h_prev)`, the outputs flat (`target`, `mask`: `[n_out]`). Returns `(hidden,
    delta_hidden, delta_out, loss)`; the gradients are `outer(z, delta_hidden)` (hidden
    matrix), `outer(hidden, delta_out)` (`w_out`) and `delta_out` (`b_out`).

    A switched-off unit gets -inf added to its input sum, so that the sigmoid gives exactly
    0 and the masking costs no kernel of its own; its delta is then 0 too (`hidden * (1 -
    hidden)`). For the units that are on this computes exactly `sigmoid(...) * mask`.

    `derivative_offset` (a Python float) is added to every sigmoid's derivative, as the
    toolkits of the thesis' time did so that saturated units still learn (protocol §4); it
    is not the gradient of the loss then. 0 computes the plain rule, bit for bit."""
    hidden = jax.nn.sigmoid(z @ w_hidden + jnp.where(hidden_mask > 0, 0.0, -jnp.inf))
    out = jax.nn.sigmoid(hidden @ w_out + b_out)
    err = (out - target) * mask
    if derivative_offset:
        delta_out = err * (out * (1.0 - out) + derivative_offset)
        slope = hidden * (1.0 - hidden) + derivative_offset * hidden_mask
        delta_hidden = (w_out @ delta_out) * slope
    else:
        delta_out = err * out * (1.0 - out)
        delta_hidden = (w_out @ delta_out) * hidden * (1.0 - hidden)
    return hidden, delta_hidden, delta_out, 0.5 * jnp.sum(err * err)


def step_gradient(params: Params, x_t, h_prev, target, mask, hidden_mask, derivative_offset=0.0):
    """Hand-written backprop of one step's loss `0.5 * sum mask * (out - target)^2`.

    Returns `(grads, hidden, loss)`; the context `h_prev` is a constant input.
    """
    n_in = params["w_in"].shape[0]
    z = _step_input(x_t, h_prev)
    hidden, delta_hidden, delta_out, loss = _step_deltas(
        hidden_matrix(params),
        params["w_out"],
        params["b_out"],
        z,
        target.reshape(-1),
        jnp.repeat(mask, n_in),
        hidden_mask,
        derivative_offset,
    )
    grads = dict(
        hidden_layer_params(jnp.outer(z, delta_hidden), n_in),
        w_out=jnp.outer(hidden, delta_out),
        b_out=delta_out,
    )
    return grads, hidden, loss


# Steps per iteration of the loop in `train_pass`. Fixed: two weight buffers take turns,
# so `two_steps` is written out for exactly two; the name keeps the index arithmetic
# and `benchmarks/profile.py` readable.
LOOP_STEPS = 2
LANES = 8  # float32 values in a 256-bit vector register: `train_pass` pads widths to it


def heavy_ball_update(
    current: jax.Array, previous: jax.Array, grad: jax.Array, on, lr, momentum
) -> jax.Array:
    """The faithful update `v = -lr * g + momentum * v; w = w + v` with the velocity kept as
    `current - previous`, the change the last update made: returns the new current weights
    `current + momentum * (current - previous) - lr * g`. Where `on = 0` it returns
    `previous` unchanged (see `train_pass`)."""
    step = momentum * (current - previous) - lr * grad
    return jnp.where(on > 0, current + step, previous)


def _kept_apart(value: jax.Array, always_true) -> jax.Array:
    """`value`, computed as an array of its own: XLA on the CPU would otherwise fuse its
    making into a consumer that reads each element many times (the `H x horizon * n_in`
    outer product), redoing it, the targets' dynamic slice included, for every weight.
    A conditional is a fusion boundary (an optimization barrier is not, on the CPU);
    `always_true` must not be batched, so that under `vmap` it stays a conditional."""
    return jax.lax.cond(always_true, lambda v: v, jnp.zeros_like, value)


def train_pass(
    params: Params,
    velocity: Params,
    x: jax.Array,
    length,
    lr=1e-3,
    momentum=0.5,
    steps=None,
    derivative_offset: float = 0.0,
):
    """One TRAINANTICIPATION pass over a log `x [T, n_in]` (protocol §1).

    At every step with at least one target: forward from the context, backprop the masked
    multi-step loss, and update, `v = -lr * g + momentum * v; w = w + v`, before the next
    step. Steps with no target (the last step, padding) change nothing. Returns
    `(params, velocity, loss)`, `loss` the mean per-step loss over the steps that trained.
    `derivative_offset` (static) is added to each sigmoid's derivative (`_step_deltas`).

    The loop runs `length - 1` steps, or `steps` (at least `length - 1`) when given. Give
    `steps` when this pass is vmapped over logs of different lengths: one bound for the
    whole batch (the data's longest log - 1, not batched). A batched trip count makes the
    vmapped loop select between old and new values of every weight at every step. Past
    `length - 1` the step is switched off, which leaves every value bit for bit unchanged.
    """
    return masked_train_pass(
        params, velocity, x, length, lr, momentum, steps=steps, derivative_offset=derivative_offset
    )


def masked_train_pass(
    params: Params,
    velocity: Params,
    x: jax.Array,
    length,
    lr=1e-3,
    momentum=0.5,
    active_hidden=None,
    active_horizon=None,
    steps=None,
    derivative_offset: float = 0.0,
):
    """`train_pass` with only the first `active_hidden` hidden units and `active_horizon`
    predictions on (traced; default all): a model zero-padded to a larger shape then
    trains exactly as the small one does, its extra weights staying zero."""
    n_in, n_hidden, horizon = shapes(params)
    padded, padded_velocity, loss = _padded_pass(
        _lane_padded(params),
        _lane_padded(velocity),
        x,
        length,
        n_in,
        horizon,
        lr,
        momentum,
        _hidden_mask(n_hidden, active_hidden, _lanes(n_hidden)),
        active_horizon,
        steps,
        derivative_offset,
    )
    n_out = horizon * n_in
    return (_unpadded(padded, n_hidden, n_out), _unpadded(padded_velocity, n_hidden, n_out), loss)


def _lanes(n: int) -> int:
    """`n` rounded up to a whole number of `LANES`."""
    return -(-n // LANES) * LANES


def _lane_padded(params: Params) -> Params:
    """`params` with the hidden units and the flat outputs zero-padded to whole `LANES`.
    Training keeps the extra weights at zero: the extra hidden units are masked and the
    extra outputs have no target."""
    n_in, n_hidden, horizon = shapes(params)
    padded = zero_padded(params, _lanes(n_hidden), horizon)
    extra_out = _lanes(horizon * n_in) - horizon * n_in
    padded["w_out"] = jnp.pad(padded["w_out"], ((0, 0), (0, extra_out)))
    padded["b_out"] = jnp.pad(padded["b_out"], (0, extra_out))
    return padded


def _unpadded(padded: Params, n_hidden: int, n_out: int) -> Params:
    """The model of `n_hidden` units and `n_out` outputs inside `_lane_padded`'s."""
    return {
        "w_in": padded["w_in"][:, :n_hidden],
        "w_ctx": padded["w_ctx"][:n_hidden, :n_hidden],
        "b_hidden": padded["b_hidden"][:n_hidden],
        "w_out": padded["w_out"][:n_hidden, :n_out],
        "b_out": padded["b_out"][:n_out],
    }


def _flat_targets_and_mask(x, length, horizon: int, active_horizon, n_out: int):
    """`targets_and_mask` flattened to `[T, horizon * n_in]` and zero-padded to `n_out`
    outputs (the padding has no target)."""
    targets, mask = targets_and_mask(x, length, horizon, active_horizon)
    t_max, _, n_in = targets.shape
    extra = ((0, 0), (0, n_out - horizon * n_in))
    return (
        jnp.pad(targets.reshape(t_max, -1), extra),
        jnp.pad(jnp.repeat(mask, n_in, axis=1), extra),
    )


def _padded_pass(
    params,
    velocity,
    x,
    length,
    n_in,
    horizon,
    lr,
    momentum,
    hidden_mask,
    active_horizon,
    steps,
    derivative_offset=0.0,
):
    """`train_pass` on a `_lane_padded` model."""
    # How the weights are kept and updated, for speed; it is the same recurrence
    # (docs/performance.md has the measurements):
    # * The hidden layer is one matrix (`hidden_matrix`): one product `[x_t, h_prev, 1] @ W`
    #   and one update kernel per step instead of two products and an update per array.
    # * Each layer is kept as its current and previous weights, velocity = current -
    #   previous (`heavy_ball_update`): one kernel reads the two and writes a step's new
    #   weights, where `v = ...` then `w = w + v` take two kernels (XLA on the CPU makes no
    #   kernel with two outputs). It rounds differently from updating a stored velocity,
    #   at the level of float32 rounding. Two buffers take turns holding the current
    #   weights, so the loop runs two steps per iteration and XLA updates both in place.
    # * The output layer's update of a step runs at the start of the next step, from the
    #   `delta_out` the loop carries: done within the step, XLA fused the making of
    #   `delta_out` into the outer product, redoing it for every weight.
    # * The loop carries the next step's input `[x_t, h_prev, 1]`, made once, and not
    #   whether a step trains (a compare, fused where it is used): each kernel of a step
    #   costs a fixed time, so fewer kernels is faster.
    # * The hidden layer and the flat outputs train zero-padded to whole `LANES`, the extra
    #   units switched off (`_lane_padded`): on the CPU, kernels over widths such as 7, 20
    #   or 70 compile to slower code than over 8, 24 or 72.
    targets, mask = _flat_targets_and_mask(
        x, length, horizon, active_horizon, params["b_out"].shape[0]
    )
    n_updates = jnp.maximum(jnp.asarray(length) - 1, 0)

    def output_update(current, previous, hidden, delta_out, on):
        grads = {"w_out": jnp.outer(hidden, delta_out), "b_out": delta_out}
        return {
            name: heavy_ball_update(current[name], previous[name], grads[name], on, lr, momentum)
            for name in grads
        }

    def trains(t):
        """1 where step `t` updates, else 0: past the log (no target) the gradient is
        exactly 0, and before step 0 there is no step."""
        return ((t >= 0) & (t < n_updates)).astype(jnp.float32)

    def step(t, w_hidden, w_hidden_previous, output_layer, z, loss_sum):
        """Step `t` with hidden weights `w_hidden` and input `z`; returns the hidden
        layer's update, written over `w_hidden_previous`, and the next step's input."""
        hidden, delta_hidden, delta_out, loss = _step_deltas(
            w_hidden,
            output_layer["w_out"],
            output_layer["b_out"],
            z,
            targets[t],
            mask[t],
            hidden_mask,
            derivative_offset,
        )
        w_hidden_previous = heavy_ball_update(
            w_hidden, w_hidden_previous, jnp.outer(z, delta_hidden), trains(t), lr, momentum
        )
        # Past the end of the log `x[t + 1]` is its last row (a dynamic slice clamps): that
        # step is switched off, and only the input's context is used.
        return w_hidden_previous, _step_input(x[t + 1], hidden), loss_sum + loss, delta_out

    # Step t uses the hidden weights in buffer `ha` (t even) or `hb` (t odd) and writes
    # its update into the other one. The output layer's update at the start of step t
    # (step t - 1's) writes buffer `a` (t even) or `b` (t odd) from the other one. Only
    # steps 0 .. n_updates - 1 train, so every later update leaves its buffer as it is.
    # Each `a` buffer starts with the current weights, each `b` with the previous. The
    # step's input `z` carries the context: its `hidden` slice is the last step's layer.
    def context(z):
        return z[n_in:-1]

    def two_steps(i, carry):
        ha, hb, a, b, z, loss_sum, delta_out = carry
        t = LOOP_STEPS * i
        a = output_update(b, a, context(z), delta_out, trains(t - 1))
        hb, z, loss_sum, delta_out = step(t, ha, hb, a, z, loss_sum)
        b = output_update(a, b, context(z), _kept_apart(delta_out, i >= 0), trains(t))
        ha, z, loss_sum, delta_out = step(t + 1, hb, ha, b, z, loss_sum)
        return ha, hb, a, b, z, loss_sum, delta_out

    w_hidden = hidden_matrix(params)
    current = {name: params[name] for name in ("w_out", "b_out")}
    previous = {name: params[name] - velocity[name] for name in current}
    init = (
        w_hidden,
        w_hidden - hidden_matrix(velocity),
        current,
        previous,
        _step_input(x[0], jnp.zeros_like(params["b_hidden"])),
        jnp.float32(0.0),
        jnp.zeros_like(params["b_out"]),
    )
    trips = n_updates if steps is None else steps
    # An odd trip count runs one more step, switched off (t >= n_updates).
    iterations = (trips + LOOP_STEPS - 1) // LOOP_STEPS
    ha, hb, a, b, z, loss_sum, delta_out = jax.lax.fori_loop(0, iterations, two_steps, init)
    # The update at the start of step LOOP_STEPS * iterations.
    a = output_update(b, a, context(z), delta_out, trains(LOOP_STEPS * iterations - 1))
    # The last update (step n_updates - 1's) wrote `ha` and `a` when n_updates is even.
    in_a = n_updates % 2 == 0

    def current_and_velocity(first, second):
        """`(current, current - previous)` of a pair of buffers (`ha, hb` or `a, b`)."""
        current = jnp.where(in_a, first, second)
        return current, current - jnp.where(in_a, second, first)

    w_hidden, hidden_velocity = current_and_velocity(ha, hb)
    params = hidden_layer_params(w_hidden, n_in)
    velocity = hidden_layer_params(hidden_velocity, n_in)
    for name in current:
        params[name], velocity[name] = current_and_velocity(a[name], b[name])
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
    steps=None,
    derivative_offset: float = 0.0,
):
    """`passes` calls of `train_pass`, cycling through the logs `logs_x [L, T, d]`:
    pass number `p` (counted on from `first_pass`) trains on log `p mod n_logs`
    (`n_logs` defaults to `L`; it may be traced), each with `steps` (see `train_pass`).
    Returns `(params, velocity, losses [passes])`."""
    return masked_train_passes(
        params,
        velocity,
        logs_x,
        logs_len,
        passes,
        first_pass,
        n_logs,
        lr,
        momentum,
        steps=steps,
        derivative_offset=derivative_offset,
    )


def masked_train_passes(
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
    derivative_offset: float = 0.0,
):
    """`train_passes` with only the first `active_hidden` hidden units and
    `active_horizon` predictions on (see `masked_train_pass`)."""
    n_logs = logs_x.shape[0] if n_logs is None else n_logs
    n_in, n_hidden, horizon = shapes(params)
    hidden_mask = _hidden_mask(n_hidden, active_hidden, _lanes(n_hidden))

    def one_pass(carry, p):
        params, velocity = carry
        log = p % n_logs
        params, velocity, loss = _padded_pass(
            params,
            velocity,
            logs_x[log],
            logs_len[log],
            n_in,
            horizon,
            lr,
            momentum,
            hidden_mask,
            active_horizon,
            steps,
            derivative_offset,
        )
        return (params, velocity), loss

    (padded, padded_velocity), losses = jax.lax.scan(
        one_pass, (_lane_padded(params), _lane_padded(velocity)), first_pass + jnp.arange(passes)
    )
    n_out = horizon * n_in
    return (_unpadded(padded, n_hidden, n_out), _unpadded(padded_velocity, n_hidden, n_out), losses)


def zeros_like(params: Params) -> Params:
    """Zero velocity with the structure of `params`."""
    return jax.tree.map(jnp.zeros_like, params)
