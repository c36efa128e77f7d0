"""metrics: offline and online prediction error against literal loops over protocol §1."""

import numpy as np
import pytest

from jaxloc.algorithms import metrics


def literal_offline(P, x, length):
    n = P.shape[1]
    e = np.zeros(len(x))
    for i in range(length):
        for j in range(1, n + 1):
            if i - j >= 0:
                e[i] += np.sum((x[i] - P[i - j, j - 1]) ** 2)
    return e / n


def literal_online(P, x, length):
    n = P.shape[1]
    e = np.zeros(len(x))
    for i in range(1, length):
        total = np.sum((x[i] - P[i - 1, 0]) ** 2)
        for j in range(1, n):
            total += np.sum((P[i, j - 1] - P[i - 1, j]) ** 2)
        e[i] = total / n
    return e


@pytest.mark.parametrize("horizon", [1, 3])
def test_errors_match_literal_definitions(horizon):
    rng = np.random.default_rng(0)
    x = rng.uniform(size=(10, 2)).astype(np.float32)
    P = rng.uniform(size=(10, horizon, 2)).astype(np.float32)
    length = 7
    np.testing.assert_allclose(
        metrics.offline_prediction_error(P, x, length),
        literal_offline(P, x, length),
        rtol=1e-5,
        atol=1e-7,
    )
    np.testing.assert_allclose(
        metrics.online_prediction_error(P, x, length),
        literal_online(P, x, length),
        rtol=1e-5,
        atol=1e-7,
    )


@pytest.mark.parametrize("horizon", [1, 3, 5])
def test_one_step_online_error_matches_the_literal_definition(horizon):
    # What an RL episode computes at each step, from P[i-1], P[i] and x_i alone; the
    # predictions are padded to 5, so `horizon=` must drop the extra ones.
    rng = np.random.default_rng(2)
    x = rng.uniform(size=(9, 3)).astype(np.float32)
    P = rng.uniform(size=(9, 5, 3)).astype(np.float32)
    want = literal_online(P[:, :horizon], x, 9)
    for i in range(1, 9):
        got = metrics.online_step_error(P[i - 1], P[i], x[i], horizon=horizon)
        np.testing.assert_allclose(got, want[i], rtol=1e-5)


def test_hand_computed_offline_error():
    # x = [0, 1, 1]; a 1-step model predicting 0.5 everywhere: e = [0, 0.25, 0.25].
    x = np.array([[0.0], [1.0], [1.0]], np.float32)
    P = np.full((3, 1, 1), 0.5, np.float32)
    np.testing.assert_allclose(metrics.offline_prediction_error(P, x, 3), [0, 0.25, 0.25])
    assert float(
        metrics.masked_mean(metrics.offline_prediction_error(P, x, 3), 3)
    ) == pytest.approx(0.5 / 3)


def test_padded_horizon_ignores_extra_predictions():
    rng = np.random.default_rng(1)
    x = rng.uniform(size=(8, 2)).astype(np.float32)
    P = rng.uniform(size=(8, 2, 2)).astype(np.float32)
    padded = np.concatenate([P, rng.uniform(size=(8, 3, 2)).astype(np.float32)], axis=1)
    for fn in (metrics.offline_prediction_error, metrics.online_prediction_error):
        np.testing.assert_allclose(fn(padded, x, 6, horizon=2), fn(P, x, 6), rtol=1e-6)


@pytest.mark.parametrize("horizon", [1, 3, 5])
def test_online_error_terms_split_the_literal_definition(horizon):
    # Predictions padded to 5, as above; the sensors are the first 2 of 3 values.
    rng = np.random.default_rng(3)
    x = rng.uniform(size=(9, 3)).astype(np.float32)
    P = rng.uniform(size=(9, 5, 3)).astype(np.float32)
    length = 7
    terms = np.asarray(metrics.online_error_terms(P, x, length, 2, horizon=horizon))
    assert terms.shape == (9, 3)
    np.testing.assert_allclose(
        terms.sum(axis=1), literal_online(P[:, :horizon], x, length), rtol=1e-5, atol=1e-7
    )
    for i in range(1, length):
        miss = (x[i] - P[i - 1, 0]) ** 2
        changed = sum(np.sum((P[i, j - 1] - P[i - 1, j]) ** 2) for j in range(1, horizon))
        want = np.array([miss[:2].sum(), miss[2:].sum(), changed]) / horizon
        np.testing.assert_allclose(terms[i], want, rtol=1e-5, atol=1e-7)
    assert np.all(terms[0] == 0) and np.all(terms[length:] == 0)
