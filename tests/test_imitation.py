"""Imitation over the anticipation network's state: the learner recovers a known policy,
ignores padding, and the grid-world sweep fits each policy to its own network's
training logs and scores it as the other learners' sweeps do."""

from __future__ import annotations

import dataclasses
import json

import follow_helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import sweep
from jaxloc.experiments import grid_world_anchored, grid_world_imitation
from jaxloc.learners import imitation, learner, ppo
from jaxloc.models import mlp
from jaxloc.runtime import config
from jaxloc.runtime.program import Program
from jaxloc.tasks.follow import GridFollow


def linear_demonstrations(key, n=600, n_obs=5, n_actions=3):
    """Steps whose action is `argmax(obs @ W)` for a fixed `W`, and as many padding rows
    of weight 0 whose actions are always 0."""
    k_w, k_obs, k_pad = jax.random.split(key, 3)
    w = jax.random.normal(k_w, (n_obs, n_actions))
    obs = jax.random.uniform(k_obs, (n, n_obs)) * 2.0 - 1.0
    pad = jax.random.uniform(k_pad, (n, n_obs)) * 2.0 - 1.0
    demos = imitation.Demonstrations(
        obs=jnp.concatenate([obs, pad]),
        action=jnp.concatenate([jnp.argmax(obs @ w, axis=-1), jnp.zeros(n, jnp.int32)]),
        weight=jnp.concatenate([jnp.ones(n), jnp.zeros(n)]),
    )
    return demos, w


def test_recovers_a_known_linear_policy_and_ignores_padding():
    demos, w = linear_demonstrations(jax.random.key(0))
    config_ = imitation.ImitationConfig(hidden=(), lr=0.05, batch_size=64, num_updates=1500)
    lr = imitation.make_learner(config_, n_obs=5, n_actions=3)
    runner, metrics = learner.run(lr, config_.num_updates, jax.random.key(1), demos)
    test_obs = jax.random.uniform(jax.random.key(2), (2000, 5)) * 2.0 - 1.0
    agree = imitation.greedy_policy(runner.params)(test_obs) == jnp.argmax(test_obs @ w, axis=-1)
    assert float(agree.mean()) > 0.95
    assert float(metrics["loss"][-100:].mean()) < float(metrics["loss"][:100].mean())
    # The padding, all action 0, would pull a third of the steps to 0 were it drawn.
    loss, accuracy = imitation.cross_entropy(runner.params, *demos)
    assert float(accuracy) > 0.95 and np.isfinite(float(loss))


def test_cross_entropy_weighs_the_steps():
    params = [{"w": jnp.zeros((2, 2)), "b": jnp.array([0.0, jnp.log(3.0)])}]  # p = (1/4, 3/4)
    obs = jnp.zeros((3, 2))
    action = jnp.array([0, 1, 1])
    loss, accuracy = imitation.cross_entropy(params, obs, action, jnp.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(loss, -(np.log(0.25) + np.log(0.75)) / 2, rtol=1e-6)
    np.testing.assert_allclose(accuracy, 0.5)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"batch_size": 0}, "batch_size must be at least 1"),
        ({"num_updates": 0}, "num_updates must be at least 1"),
        ({"lr": 0.0}, "lr must be positive"),
        ({"hidden": (8, 0)}, "hidden layers need at least one unit"),
    ],
)
def test_bad_settings_are_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        imitation.ImitationConfig(**fields)


SWEEP = """
[source]
results = "{source}"
horizons = [3]
[schedule]
eval_every = 4
chunk_updates = 8
attempts = 3
max_steps = 12
[imitation]
hidden = [8]
lr = 0.01
batch_size = 16
num_updates = 16
"""


def test_the_sweep_fits_each_network_to_its_own_logs(tiny_grid_run, tmp_path):
    cfg_path = tmp_path / "imitation.toml"
    cfg_path.write_text(SWEEP.format(source=tiny_grid_run))
    out = tmp_path / "run"
    name = "grid_world_imitation"
    assert sweep.main([name, "--config", str(cfg_path), "--out", str(out), "--no-figures"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    # One policy per 3-step network of the source run: 2 log counts x 2 seeds.
    assert [c["horizon"] for c in summary["configurations"]] == [3] * 2
    saved = np.load(out / "metrics.npz")
    values, names = saved["metrics"], list(saved["metric_names"])
    assert values.shape == (4, 4, len(grid_world_imitation.METRICS))
    for metric in ("completion", "train_accuracy"):
        assert (
            (values[..., names.index(metric)] >= 0) & (values[..., names.index(metric)] <= 1)
        ).all()
    assert (
        (values[..., names.index("steps")] >= 1) & (values[..., names.index("steps")] <= 12)
    ).all()

    # The demonstrations are the network's own training logs: its first `train_logs`.
    cfg = config.load(cfg_path, grid_world_imitation.Config)
    plan = grid_world_imitation.make_plan(cfg)
    group = plan.groups[0]
    row = jax.tree.map(lambda a: a[0], group.rows)
    demos = grid_world_imitation.demonstrations(group.static, row, plan.data)
    seed, count = int(row["seed"]), int(row["train_logs"])
    assert float(demos.weight.sum()) == plan.data["train_len"][seed][:count].sum()
    assert {int(r) for r in group.rows["train_logs"]} == {1, 2}

    # The CLI's run is the program's, chunk by chunk, with the reference strategy.
    program = Program(grid_world_imitation, plan, ["map"] * len(plan.groups))
    states, chunks = program.init(), []
    for chunk in range(2):
        states, chunk_values = program.chunk(states, chunk * program.evals_per_chunk)
        chunks.append(np.concatenate(chunk_values))
    np.testing.assert_allclose(np.concatenate(chunks, axis=1), values, rtol=1e-5, atol=1e-5)
    # `fitted_policy` is that final policy, bit for bit (what grid_world_anchored starts from).
    final = program.to_host(states)[0]
    spec = dataclasses.replace(group.static, learner=cfg.imitation)
    fitted = jax.jit(
        lambda r: grid_world_imitation.fitted_policy(spec, r, plan.data, cfg.imitation)
    )(row)
    for a, b in zip(jax.tree.leaves(fitted), jax.tree.leaves(final.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[0])


def test_the_kl_to_the_anchor():
    logits = jnp.log(jnp.array([[0.5, 0.5], [0.9, 0.1]]))
    anchor = jnp.log(jnp.array([[0.9, 0.1], [0.9, 0.1]]))
    want = (0.5 * np.log(0.5 / 0.9) + 0.5 * np.log(0.5 / 0.1)) / 2
    np.testing.assert_allclose(ppo.kl_to_anchor(logits, anchor), want, rtol=1e-6)
    np.testing.assert_allclose(ppo.kl_to_anchor(anchor, anchor), 0.0, atol=1e-7)


def test_ppo_from_a_given_actor_starts_there_and_the_anchor_holds_it():
    """With `actor`, the learner's policy starts as it; with `anchor_coef = 0` nothing
    holds it (no anchor), with a large one the updates stay near it."""
    env = GridFollow()
    task = follow_helpers.straight_params()
    n_obs = env.observation_space(task).shape[0]
    actor = mlp.init(jax.random.key(7), (n_obs, 8, env.num_actions))
    small = dict(num_envs=2, num_steps=8, num_updates=4, num_minibatches=2, hidden=(8,))
    obs = jax.random.uniform(jax.random.key(8), (64, n_obs))
    drift = {}
    for coef in (0.0, 100.0):
        lr = ppo.make_learner(ppo.PPOConfig(**small, ent_coef=1.0, anchor_coef=coef), env)
        runner = lr.init(jax.random.key(9), task, actor=actor)
        for a, b in zip(jax.tree.leaves(runner.params["actor"]), jax.tree.leaves(actor)):
            np.testing.assert_array_equal(a, b)
        assert (runner.anchor is None) == (coef == 0.0)
        for i in range(4):
            runner, _ = jax.jit(lr.update)(runner, jax.random.key(10 + i), task)
        drift[coef] = float(
            ppo.kl_to_anchor(mlp.apply(runner.params["actor"], obs), mlp.apply(actor, obs))
        )
    assert drift[100.0] < drift[0.0]


ANCHORED = (
    SWEEP
    + """
[ppo]
num_envs = 2
num_steps = 8
num_updates = 16
num_minibatches = 2
hidden = [8]
anchor_coef = 1.0
"""
)


def test_the_anchored_sweep_starts_from_the_imitation_policy(tiny_grid_run, tmp_path):
    cfg_path = tmp_path / "anchored.toml"
    cfg_path.write_text(ANCHORED.format(source=tiny_grid_run))
    cfg = config.load(cfg_path, grid_world_anchored.Config)
    plan = grid_world_anchored.make_plan(cfg)
    group = plan.groups[0]
    row = jax.tree.map(lambda a: a[0], group.rows)
    state = jax.jit(lambda r: grid_world_anchored.init(group.static, r, plan.data))(row)
    spec = dataclasses.replace(group.static, learner=cfg.imitation)
    fitted = jax.jit(
        lambda r: grid_world_imitation.fitted_policy(spec, r, plan.data, cfg.imitation)
    )(row)
    for a, b, c in zip(*map(jax.tree.leaves, (state.params["actor"], state.anchor, fitted))):
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, c)
    out = tmp_path / "run"
    argv = ["grid_world_anchored", "--config", str(cfg_path), "--out", str(out), "--no-figures"]
    assert sweep.main(argv) == 0
    values = np.load(out / "metrics.npz")["metrics"]
    assert values.shape == (4, 4, len(grid_world_anchored.METRICS)) and np.isfinite(values).all()


def test_the_anchor_needs_the_imitation_policy_shape(tiny_grid_run, tmp_path):
    cfg_path = tmp_path / "anchored.toml"
    cfg_path.write_text(
        ANCHORED.format(source=tiny_grid_run).replace(
            "hidden = [8]\nanchor", "hidden = [4]\nanchor"
        )
    )
    with pytest.raises(
        config.ConfigError, match=r"imitation.hidden \[8\] must be ppo.hidden \[4\]"
    ):
        grid_world_anchored.validate(config.load(cfg_path, grid_world_anchored.Config))
