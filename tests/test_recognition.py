"""Recognition by a bank of networks: `jaxloc.algorithms.recognition` against hand-written
loops, and the `grid_world_recognition` sweep end to end."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc.algorithms import recognition
from jaxloc.experiments import grid_world_recognition as rec
from jaxloc.models import elman
from jaxloc.runtime.config import ConfigError


def sigmoid(z):
    return 1 / (1 + np.exp(-z))


def loop_online_errors(params, x, length, newest=False):
    """Online errors of one network along one log, step by step (protocol §1); with
    `newest`, only how far the newest prediction misses `x_t`."""
    p = {k: np.asarray(v, np.float64) for k, v in params.items()}
    n_in, horizon = x.shape[1], p["w_out"].shape[1] // x.shape[1]
    h = np.zeros(p["w_ctx"].shape[0])
    errors, previous = np.zeros(x.shape[0]), None
    for t in range(length):
        h = sigmoid(x[t] @ p["w_in"] + h @ p["w_ctx"] + p["b_hidden"])
        preds = sigmoid(h @ p["w_out"] + p["b_out"]).reshape(horizon, n_in)
        if t > 0:
            total = np.sum((x[t] - previous[0]) ** 2)
            for j in range(1, 1 if newest else horizon):
                total += np.sum((preds[j - 1] - previous[j]) ** 2)
            errors[t] = total / horizon
        previous = preds
    return errors


def loop_recognize(bank, x, length, window, newest=False, calibration=None):
    """`recognize` written as loops over networks and steps."""
    networks = [{k: v[i] for k, v in bank.items()} for i in range(bank["w_in"].shape[0])]
    errors = np.stack([loop_online_errors(p, x, length, newest) for p in networks])
    if calibration is not None:
        errors = errors / np.asarray(calibration)[:, None]
    winner, margin = np.full(x.shape[0], -1), np.zeros(x.shape[0])
    for t in range(length):
        scores = errors[:, max(0, t - window + 1) : t + 1].mean(axis=1)
        order = np.argsort(scores, kind="stable")
        winner[t], margin[t] = order[0], scores[order[1]] - scores[order[0]]
    return winner, margin


def random_bank(key, n_networks, n_in=4, hidden=5, horizon=3, scale=2.0):
    keys = jax.random.split(key, n_networks)
    bank = jax.vmap(lambda k: elman.init_params(k, n_in, hidden, horizon, "uniform"))(keys)
    return {k: v * scale for k, v in bank.items()}  # larger weights: distinct errors


@pytest.mark.parametrize("window", [1, 3, 50])
def test_recognize_matches_a_loop(window):
    bank = random_bank(jax.random.key(0), 3)
    x = np.asarray(jax.random.uniform(jax.random.key(1), (12, 4)))
    length = 9
    winner, margin = jax.jit(recognition.recognize)(bank, x, length, window)
    want_winner, want_margin = loop_recognize(bank, x, length, window)
    np.testing.assert_array_equal(np.asarray(winner), want_winner)
    np.testing.assert_allclose(np.asarray(margin), want_margin, rtol=1e-4, atol=1e-6)
    assert np.all(np.asarray(winner)[length:] == -1)


@pytest.mark.parametrize("score", ["online", "newest"])
def test_recognize_by_either_score_over_calibration_means_matches_a_loop(score):
    bank = random_bank(jax.random.key(0), 3)
    x = np.asarray(jax.random.uniform(jax.random.key(1), (12, 4)))
    calibration = np.array([0.5, 2.0, 1.0], np.float32)
    run = jax.jit(recognition.recognize, static_argnames="score")
    winner, margin = run(bank, x, 9, 4, score=score, calibration=calibration)
    want_winner, want_margin = loop_recognize(bank, x, 9, 4, score == "newest", calibration)
    np.testing.assert_array_equal(np.asarray(winner), want_winner)
    np.testing.assert_allclose(np.asarray(margin), want_margin, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("window,score,calibrated", [(4, "online", False), (3, "newest", True)])
def test_the_recognizer_stepped_along_a_drive_gives_recognize_s_answers(window, score, calibrated):
    bank = random_bank(jax.random.key(2), 3)
    x = jax.random.uniform(jax.random.key(3), (11, 4))
    calibration = jnp.array([0.5, 2.0, 1.0]) if calibrated else None
    recognizer = recognition.Recognizer(bank, calibration, window=window, score=score)
    step = jax.jit(recognition.Recognizer.step)
    state, online = recognizer.init(), []
    for t in range(x.shape[0]):
        state, winner, margin = step(recognizer, state, x[t])
        online.append((int(winner), float(margin)))
    want_winner, want_margin = recognition.recognize(bank, x, 11, window, score, calibration)
    np.testing.assert_array_equal([w for w, _ in online], np.asarray(want_winner))
    margins = [m for _, m in online]
    np.testing.assert_allclose(margins, np.asarray(want_margin), rtol=1e-5, atol=1e-7)
    assert int(state.step) == 11


def test_recognize_refuses_a_window_below_1_a_lone_network_and_an_unknown_score():
    bank = random_bank(jax.random.key(0), 2)
    x = np.zeros((5, 4), np.float32)
    with pytest.raises(ValueError, match="window must be at least 1 step, got 0"):
        recognition.recognize(bank, x, 5, 0)
    lone = jax.tree.map(lambda v: v[:1], bank)
    with pytest.raises(ValueError, match="at least two networks to choose from, got 1"):
        recognition.recognize(lone, x, 5, 3)
    with pytest.raises(ValueError, match="score must be one of"):
        recognition.recognize(bank, x, 5, 3, score="offline")
    with pytest.raises(ValueError, match="window must be at least 1 step, got 0"):
        recognition.Recognizer(bank, window=0)
    with pytest.raises(ValueError, match="at least two networks to choose from, got 1"):
        recognition.Recognizer(lone)
    with pytest.raises(ValueError, match="score must be one of"):
        recognition.Recognizer(bank, score="offline")


def test_window_means_known_answer():
    values = jnp.array([[1.0, 2.0, 3.0, 4.0, 5.0]])
    means = recognition.window_means(values, 4, 2)
    np.testing.assert_allclose(np.asarray(means), [[1.0, 1.5, 2.5, 3.5, 0.0]])


def test_winner_and_margin_breaks_ties_to_the_lower_index():
    scores = jnp.array([[1.0, 0.5, 2.0], [1.0, 0.7, 1.0]])
    winner, margin = recognition.winner_and_margin(scores, 3)
    np.testing.assert_array_equal(np.asarray(winner), [0, 0, 1])
    np.testing.assert_allclose(np.asarray(margin), [0.0, 0.2, 1.0], atol=1e-6)


def test_lead_step_known_answers():
    winner = jnp.array([0, 1, 1, 0, 1, 1, -1])
    assert int(recognition.lead_step(winner, 6, 1)) == 4
    assert int(recognition.lead_step(winner, 6, 0)) == 6  # wrong at the end: never
    assert int(recognition.lead_step(jnp.array([2, 2, 2]), 3, 2)) == 0


def test_nearest_window_scores_match_brute_force():
    rng = np.random.default_rng(0)
    refs = rng.random((3, 6, 2)).astype(np.float32)
    ref_len = np.array([6, 4, 5], np.int32)
    label = np.array([0, 1, 1], np.int32)
    x = rng.random((5, 2)).astype(np.float32)
    window = 3
    got = recognition.nearest_window_scores(refs, ref_len, label, 2, x, window)

    def windowed(log, t):
        rows = [log[s] if s >= 0 else np.zeros(2) for s in range(t - window + 1, t + 1)]
        return np.concatenate(rows)

    want = np.full((2, 5), np.inf)
    for t in range(5):
        for r in range(3):
            for s in range(ref_len[r]):
                d = np.sum((windowed(x, t) - windowed(refs[r], s)) ** 2)
                want[label[r], t] = min(want[label[r], t], d)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)


def test_parting_cells_of_the_six_paths():
    # original and overlapping share 42 cells; different and long_down 16 (down 15);
    # cross 16 with original (right 15); comb 9 (right 8).
    cells = rec.parting_cells(rec.Config())
    np.testing.assert_array_equal(cells, [42, 42, 16, 16, 16, 9])


@pytest.mark.parametrize(
    "table, message",
    [
        ({"grid": {"paths": ["original", "spiral"]}}, "unknown path 'spiral'"),
        ({"grid": {"paths": ["original", "original"]}}, "duplicates"),
        ({"grid": {"paths": ["original"]}}, "2 paths or more"),
        ({"grid": {"horizon": 41, "paths": ["original", "cross"]}}, "cross path"),
        ({"recognition": {"window": 0}}, "recognition.window must be > 0"),
        ({"recognition": {"baseline_window": 0}}, "baseline_window must be > 0"),
        ({"world": {"max_log_len": 100}}, "shorter than the original path"),
    ],
)
def test_bad_recognition_configs_are_refused(table, message):
    from jaxloc.runtime import config

    cfg = config.from_dict(rec.Config, table)
    with pytest.raises(ConfigError, match=message):
        rec.validate(cfg)


TWO_PATHS = """
[sweep]
seeds = 2
passes = 1000
eval_every = 100
chunk_passes = 500
root_seed = 1

[grid]
horizon = 3
hidden = [6]
train_logs = [2]
paths = ["cross", "long_down"]

[training]
lr = 0.05

[world]
contrast = "stretch"  # the shipped recognition sweep's worlds

[recognition]
drives = 3
validation_drives = 2
window = 5
baseline_window = 4
"""


def test_a_bank_of_two_networks_tells_two_paths_apart(tmp_path):
    """Networks trained briefly on two paths that part at the first step name every
    held-out drive's path by its end, and the outputs agree with each other."""
    from sweep_helpers import run_tiny

    out = run_tiny("grid_world_recognition", TWO_PATHS, tmp_path)
    summary = json.loads((out / "recognition.json").read_text())
    bank = summary["configurations"][0]["bank"]
    assert bank["end_accuracy"] == 1.0
    assert np.sum(bank["confusion"]) == 2 * 2 * 3  # seeds x paths x drives
    with np.load(out / "recognition.npz") as f:
        winner, length = f["winner"][0], f["drive_len"]
        ends = np.take_along_axis(winner, (length - 1)[..., None], axis=-1)[..., 0]
        np.testing.assert_array_equal(ends, np.broadcast_to([[0], [1]], ends.shape))
        # The paths share only the start cell: they part at the first successful move.
        assert np.all(f["parting_step"] >= 1) and np.median(f["parting_step"]) == 1
    for path in json.loads((out / "summary.json").read_text())["configurations"]:
        assert path["final"]["online_own"]["max"] < path["final"]["online_others"]["min"]
    conf = summary["configurations"][0]
    # The chosen score is the best on the validation drives, and its test result is the bank's.
    best = max(conf["candidates"], key=lambda row: row["validation_accuracy"])
    assert conf["score"] == best["score"]
    chosen = next(row for row in conf["candidates"] if row["score"] == conf["score"])
    assert chosen["test"] == bank
    # Integrated over a 1-step window, the baseline is the baseline afresh.
    (one_step,) = [row for row in conf["by_window"] if row["window"] == 1]
    assert one_step["baseline_end_accuracy"] == conf["baseline_afresh"]["end_accuracy"]


def test_validation_drives_are_drawn_apart_from_the_test_drives():
    from jaxloc.runtime import config

    cfg = config.from_dict(
        rec.Config,
        {
            "sweep": {"seeds": 1},
            "grid": {"paths": ["cross", "long_down"], "train_logs": [1]},
            "recognition": {"drives": 2, "validation_drives": 3},
        },
    )
    data = rec.make_data(cfg)
    assert data["val_x"].shape[:3] == (1, 2, 3) and data["drive_x"].shape[:3] == (1, 2, 2)
    for p in range(2):
        for a in data["val_x"][0, p]:
            assert all(not np.array_equal(a, b) for b in data["drive_x"][0, p])
    more = rec.make_data(dataclasses.replace(cfg, recognition=rec.RecognitionSection(drives=2)))
    # The test drives do not depend on how many validation drives are drawn (past the
    # longest log, the sets are cut to their longest).
    np.testing.assert_array_equal(more["drive_len"], data["drive_len"])
    t = min(more["drive_x"].shape[3], data["drive_x"].shape[3])
    np.testing.assert_array_equal(more["drive_x"][:, :, :, :t], data["drive_x"][:, :, :, :t])


def test_the_candidate_chosen_is_the_best_on_validation_ties_to_the_earlier():
    from jaxloc.experiments import recognition_common as common

    right = np.zeros((3, len(common.CANDIDATES), 2, 2), bool)  # [seeds, C, paths, drives]
    right[:, 0, 0] = True  # online: half right
    right[:, 2, :] = True  # online/calibrated: all right
    right[0, 2, 1, 1] = False  # ... but one drive on seed 0
    chosen, rows = common.choose_candidate(right)
    assert common.CANDIDATES[chosen] == ("online", True)
    assert rows[2]["seeds_above_online"] == 3 and rows[1]["seeds_below_online"] == 3
    assert rows[2]["validation_accuracy"] == (1 + 1 + 0.75) / 3
    right[:, 3] = right[:, 2]
    assert common.choose_candidate(right)[0] == chosen  # a tie goes to the earlier


def test_own_means_known_answer():
    from jaxloc.experiments import recognition_common as common

    errors = jnp.array(
        [[[1.0, 1.0, 0.0], [5.0, 5.0, 0.0]], [[2.0, 2.0, 2.0], [3.0, 3.0, 3.0]]]
    )  # [drives, K, T]: drive 0 on path 0 (2 steps), drive 1 on path 1 (3 steps)
    means = common.own_means(errors, jnp.array([2, 3]), jnp.array([0, 1]), 2)
    np.testing.assert_allclose(np.asarray(means), [1.0, 3.0])


def test_distance_to_a_route_known_answers():
    from jaxloc.experiments import sonar_recognition as sonar_rec

    route = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    points = np.array([[2.0, 1.0], [5.0, 1.0], [-3.0, -4.0], [4.0, 3.0]])
    np.testing.assert_allclose(sonar_rec.point_to_route(points, route), [1.0, 1.0, 5.0, 0.0])


TINY_SONAR = """
[sweep]
seeds = 1
passes = 20
eval_every = 10
chunk_passes = 10

[grid]
horizon = 4
hidden = [3]
routes = ["training", "different"]

[abstraction]
passes = 20
eval_every = 10
lr = 0.01

[drives]
starts = 2
validation_starts = 2

[recognition]
window = 50
"""


def test_the_sonar_recognition_sweep_recognises_every_drive(tmp_path):
    """A tiny sonar run writes a recognition of every drive of both routes from their
    perturbed starts, each parting from the other route before its end."""
    from sweep_helpers import run_tiny

    out = run_tiny("sonar_recognition", TINY_SONAR, tmp_path)
    summary = json.loads((out / "recognition.json").read_text())
    assert summary["paths"] == ["training", "different"]
    bank = summary["configurations"][0]["bank"]
    assert np.sum(bank["confusion"]) == 2 * 2  # routes x starts
    with np.load(out / "recognition.npz") as f:
        length, parting, winner = f["drive_len"], f["parting_step"], f["winner"][0]
        assert np.all((parting >= 0) & (parting < length))
        steps = np.arange(winner.shape[-1])
        assert np.all((winner >= 0) == (steps < length[..., None]))
        assert f["starts"].shape == (2, 2, 3)
