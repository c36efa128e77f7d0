"""Padding never changes results, and a new log length does not recompile."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.models import elman


def random_log(key, t_max, length, n_in=4):
    x = jax.random.uniform(key, (t_max, n_in))
    garbage = 10.0 * jax.random.normal(jax.random.fold_in(key, 1), (t_max, n_in))
    return jnp.where(jnp.arange(t_max)[:, None] < length, x, garbage)  # padding never read


def test_padded_log_trains_exactly_like_the_unpadded_one():
    params = elman.init_params(jax.random.key(0), 4, 6, 3)
    velocity = elman.zeros_like(params)
    x = random_log(jax.random.key(1), 40, 17)
    short = elman.train_pass(params, velocity, x[:17], 17)
    long = elman.train_pass(params, velocity, x, 17)
    for a, b in zip(jax.tree.leaves(short), jax.tree.leaves(long)):
        np.testing.assert_array_equal(a, b)
    preds_short, _ = elman.predict_log(params, x[:17], 17)
    preds_long, hidden_long = elman.predict_log(params, x, 17)
    np.testing.assert_array_equal(preds_short, preds_long[:17])
    assert np.all(np.asarray(preds_long[17:]) == 0) and np.all(np.asarray(hidden_long[17:]) == 0)


def test_a_shared_trip_count_trains_bit_for_bit_like_each_logs_own():
    """`train_pass(steps=)` runs past a log's end with the update switched off: vmapped
    over logs of different lengths it gives exactly what each log's own loop gives. The
    vmapped loop with each log's own trip count is another compiled program, whose fused
    multiply-adds may round a last bit differently: it must agree to float32 rounding."""
    lengths = jnp.array([17, 26, 9, 1, 2])  # odd and even numbers of updates
    keys = jax.random.split(jax.random.key(6), 5)
    params = jax.vmap(lambda k: elman.init_params(k, 4, 6, 3))(keys)
    velocity = jax.tree.map(lambda p: 0.01 * p, params)  # momentum must be kept, not decayed
    x = jax.vmap(lambda k, n: random_log(k, 40, n))(keys, lengths)
    own = jax.vmap(lambda p, v, x, n: elman.train_pass(p, v, x, n, lr=0.05))(
        params, velocity, x, lengths
    )
    shared = jax.vmap(lambda p, v, x, n: elman.train_pass(p, v, x, n, lr=0.05, steps=39))(
        params, velocity, x, lengths
    )
    for a, b in zip(jax.tree.leaves(own), jax.tree.leaves(shared)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    one = elman.train_pass(
        jax.tree.map(lambda a: a[0], params),
        jax.tree.map(lambda a: a[0], velocity),
        x[0],
        17,
        lr=0.05,
    )
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(shared)):
        np.testing.assert_array_equal(a, b[0])
    assert not np.array_equal(shared[0]["w_out"][0], params["w_out"][0])  # it did train


def test_padded_units_change_nothing():
    n_in, hidden, horizon = 4, 5, 2
    params = elman.init_params(jax.random.key(2), n_in, hidden, horizon)
    velocity = elman.zeros_like(params)
    big = elman.zero_padded(params, 9, 4)
    big_velocity = elman.zeros_like(big)
    x = random_log(jax.random.key(3), 30, 25, n_in)
    for _ in range(3):
        params, velocity, loss = elman.train_pass(params, velocity, x, 25, lr=0.05)
        big, big_velocity, big_loss = elman.masked_train_pass(
            big, big_velocity, x, 25, lr=0.05, active_hidden=hidden, active_horizon=horizon
        )
    np.testing.assert_allclose(big_loss, loss, rtol=1e-6)
    unpadded = elman.zero_padded(params, 9, 4)
    for k in params:
        np.testing.assert_allclose(big[k], unpadded[k], rtol=1e-5, atol=1e-7)
    preds, _ = elman.predict_log(params, x, 25)
    big_preds, _ = elman.predict_log(big, x, 25)  # the extra units have no outgoing weight
    np.testing.assert_allclose(big_preds[:, :horizon], preds, rtol=1e-5, atol=1e-7)


def test_new_log_length_does_not_recompile():
    traces = []

    @jax.jit
    def train(params, velocity, x, length):
        traces.append(1)
        return elman.train_pass(params, velocity, x, length)

    params = elman.init_params(jax.random.key(4), 4, 5, 2)
    velocity = elman.zeros_like(params)
    x = random_log(jax.random.key(5), 30, 30)
    losses = [train(params, velocity, x, jnp.int32(n))[2] for n in (10, 20, 30)]
    assert len(traces) == 1
    assert len({float(v) for v in losses}) == 3  # the lengths really differ

    predicts = []

    @jax.jit
    def predict(params, x, length):
        predicts.append(1)
        return elman.predict_log(params, x, length)

    for n in (5, 25):
        predict(params, x, jnp.int32(n))
    assert len(predicts) == 1


def test_training_set_error_over_the_first_logs_only():
    from jaxloc.experiments import grid_world as sweep_module

    key = jax.random.key(5)
    params = elman.init_params(key, 7, 6, 3)
    x = jax.random.uniform(jax.random.fold_in(key, 1), (5, 30, 7))
    length = jnp.array([30, 25, 20, 28, 10])
    each = [
        sweep_module.mean_offline_error(params, x[i : i + 1], length[i : i + 1]) for i in range(5)
    ]
    np.testing.assert_allclose(
        sweep_module.mean_offline_error(params, x, length, 3), np.mean(each[:3]), rtol=1e-6
    )
    np.testing.assert_allclose(
        sweep_module.mean_offline_error(params, x, length), np.mean(each), rtol=1e-6
    )
    # In blocks of 2 of the 5 logs: the last block runs past the end, and counts none of it.
    for count in (1, 3, 5):
        np.testing.assert_allclose(
            sweep_module.mean_offline_error(params, x, length, count, block=2),
            np.mean(each[:count]),
            rtol=1e-6,
        )


def test_logs_cut_after_the_longest_give_the_same_errors():
    from jaxloc.experiments import grid_world as sweep_module

    cfg = sweep_module.Config()
    cfg = dataclasses.replace(
        cfg,
        sweep=dataclasses.replace(cfg.sweep, seeds=2),
        grid=dataclasses.replace(cfg.grid, train_logs=(3,)),
        eval=dataclasses.replace(cfg.eval, test_logs=3, overlapping_logs=3, different_logs=3),
    )
    data = sweep_module.make_data(cfg)
    trimmed = sweep_module.trim_logs(data)
    params = elman.init_params(jax.random.key(2), 7, 6, 3)
    error = jax.jit(sweep_module.mean_offline_error)  # one program per shape, for both seeds
    for name in ("train", *sweep_module.EVAL_SETS):
        x, length = data[f"{name}_x"], data[f"{name}_len"]
        longest = int(length.max())
        assert trimmed[f"{name}_x"].shape == x.shape[:2] + (longest, 7)
        assert np.all(np.asarray(x[:, :, longest:]) == 0)  # only zero rows were cut
        for seed in range(2):
            np.testing.assert_allclose(
                error(params, trimmed[f"{name}_x"][seed], trimmed[f"{name}_len"][seed]),
                error(params, x[seed], length[seed]),
                rtol=1e-6,
            )
