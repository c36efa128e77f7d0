"""The one-program sweep: same numbers under every batch strategy, chunk size and device
count; the CLI writes its results and resumes bit-identically."""

import dataclasses
import gc
import itertools
import json
import sys

import jax
import numpy as np
import pytest
from sweep_helpers import TINY_GRID_WORLD

from jaxloc import sweep
from jaxloc.experiments import grid_world
from jaxloc.runtime import config, results
from jaxloc.runtime.program import Program, parse_strategy


@pytest.fixture(scope="module")
def tiny_cfg(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.toml"
    path.write_text(TINY_GRID_WORLD)
    return config.load(path, grid_world.Config)


def run_program(cfg, strategy, devices=None):
    """`strategy` for every group, or a list of one per group."""
    plan = grid_world.make_plan(cfg)
    strategies = [strategy] * len(plan.groups) if isinstance(strategy, str) else strategy
    program = Program(grid_world, plan, strategies, devices=devices)
    states = program.init()
    chunks = []
    for chunk in range(plan.passes // plan.chunk_passes):
        states, values = program.chunk(states, chunk * program.evals_per_chunk)
        chunks.append(np.concatenate(values))
    return np.concatenate(chunks, axis=1), program.to_host(states)


@pytest.fixture(scope="module")
def reference(tiny_cfg):
    return run_program(tiny_cfg, "map")


# One program per order, a strategy per group (n1_h3, n1_h5, n3_h3, n3_h5): each
# strategy meets both horizons and both hidden sizes, for half the compiling of running
# every strategy on every group.
STRATEGIES = ["vmap", "chunk2", "vmap+1", "chunk1+2"]


@pytest.mark.parametrize("strategies", [STRATEGIES, STRATEGIES[::-1]], ids=["forward", "reversed"])
def test_strategies_agree(tiny_cfg, reference, strategies):
    metrics, states = run_program(tiny_cfg, strategies)
    np.testing.assert_allclose(metrics, reference[0], rtol=1e-6, atol=1e-6)
    for a, b in zip(jax.tree.leaves(states), jax.tree.leaves(reference[1])):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_chunk_size_and_device_count_do_not_matter(tiny_cfg, reference):
    assert len(jax.devices()) == 2
    one_chunk = dataclasses.replace(
        tiny_cfg, sweep=dataclasses.replace(tiny_cfg.sweep, chunk_passes=40)
    )
    metrics, _ = run_program(one_chunk, "map", devices=jax.devices()[:1])
    np.testing.assert_allclose(metrics, reference[0], rtol=1e-6, atol=1e-6)


def test_training_reduces_the_error(reference):
    metrics = reference[0]
    names = grid_world.METRICS
    train = metrics[:, :, names.index("train")]
    assert np.all(train[:, -1] < train[:, 0])
    completion = metrics[:, :, names.index("control_completion")]
    assert np.all((completion >= 0) & (completion <= 1))


def test_cli_writes_results_and_resumes_identically(tmp_path, monkeypatch, capsys, request):
    cfg_path = tmp_path / "tiny.toml"
    cfg_path.write_text(TINY_GRID_WORLD)
    out = tmp_path / "out"
    args = ["grid_world", "--config", str(cfg_path), "--out", str(out), "--no-figures"]
    # The commit recorded is the one of the code the process started with, for every run
    # it makes (as an ablation's variants are).
    commits = itertools.chain(["as started"], itertools.repeat("committed later"))
    monkeypatch.setattr(results, "git_commit", lambda: next(commits))
    results.imported_commit.cache_clear()  # as if this process started now
    request.addfinalizer(results.imported_commit.cache_clear)
    assert sweep.main(args) == 0
    for name in ("metrics.npz", "summary.json", "summary.md", "provenance.json", "config.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["configurations"]) == 8 and summary["passes"] == 40
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["experiments"] == 16 and provenance["compile_seconds"] > 0
    assert provenance["git_commit"] == "as started" and provenance["sweep"] == "grid_world"
    first = np.load(out / "metrics.npz")["metrics"]
    # Damage the newest checkpoint, its arrays only and then every file: each time resume
    # warns, falls back to the one before it and recomputes the last chunk. Nothing else
    # is reported: the reads orbax abandons raise no error that would print a traceback.
    unreported = []
    gc.collect()  # what earlier tests left behind is reported now, not below
    monkeypatch.setattr(sys, "unraisablehook", unreported.append)
    steps = sorted(
        (p for p in (out / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name)
    )
    assert [p.name for p in steps] == ["1", "2"]
    for damaged in ("arrays", "everything"):
        for f in steps[-1].rglob("*"):
            if damaged == "everything" and f.is_file():
                f.write_bytes(b"damaged")
            elif f.is_file() and not f.name.endswith(("METADATA", "commit_success.txt")):
                f.write_bytes(b"")
        with pytest.warns(UserWarning, match="checkpoint 2 is unreadable"):
            assert sweep.main(args + ["--resume"]) == 0
        assert not unreported, (damaged, unreported)
        np.testing.assert_array_equal(np.load(out / "metrics.npz")["metrics"], first)
        assert json.loads((out / "provenance.json").read_text())["resumed_from_chunk"] == 1
    # Each resume keeps the records of the runs before it, oldest first.
    earlier = json.loads((out / "provenance.json").read_text())["earlier"]
    assert [run["resumed_from_chunk"] for run in earlier] == [None, 1]
    assert all(run["git_commit"] == "as started" for run in earlier)
    assert earlier[0]["experiments"] == 16 and earlier[0]["run_seconds"] > 0
    assert all("earlier" not in run for run in earlier)
    # --force replaces the run and names what it keeps, such as an analysis of the old one.
    (out / "localization").mkdir()
    (out / "localization" / "probe.json").write_text("{}")
    (out / "metrics.npz").write_bytes(b"old")
    assert sweep.main(args + ["--force"]) == 0
    assert "--force kept what this sweep does not write" in capsys.readouterr().err
    assert (out / "localization" / "probe.json").read_text() == "{}"
    np.testing.assert_array_equal(np.load(out / "metrics.npz")["metrics"], first)
    assert "earlier" not in json.loads((out / "provenance.json").read_text())


def test_a_diverging_experiment_is_reported_and_isolated(tiny_cfg, reference):
    plan = grid_world.make_plan(tiny_cfg)
    group = plan.groups[0]
    rows = dict(group.rows)
    rows["lr"] = rows["lr"].copy()
    rows["lr"][1] = np.inf  # absurd: this one experiment turns to NaN
    poisoned = dataclasses.replace(
        plan, groups=(dataclasses.replace(group, rows=rows), *plan.groups[1:])
    )
    program = Program(grid_world, poisoned, ["map"] * len(plan.groups))
    states = program.init()
    chunks = []
    for chunk in range(plan.passes // plan.chunk_passes):
        states, values = program.chunk(states, chunk * program.evals_per_chunk)
        chunks.append(np.concatenate(values))
    metrics = np.concatenate(chunks, axis=1)
    bad = ~np.isfinite(metrics).all(axis=(1, 2))
    assert bad.tolist() == [i == 1 for i in range(len(bad))]
    np.testing.assert_allclose(metrics[~bad], reference[0][~bad], rtol=1e-6, atol=1e-6)
    arrays = results.metrics_arrays(
        metrics,
        plan.metric_names,
        plan.eval_every * np.arange(1, plan.n_evals + 1),
        np.concatenate([g.rows["config_id"] for g in plan.groups]),
        np.concatenate([g.rows["seed"] for g in plan.groups]),
        plan.configurations,
    )
    summary = results.summarize(arrays)
    culprit = {"config_id": int(group.rows["config_id"][1]), "seed": int(group.rows["seed"][1])}
    assert [{k: f[k] for k in culprit} for f in summary["non_finite"]] == [culprit]


def test_a_checkpoint_moves_between_device_counts(tiny_cfg):
    # One group of three experiments: padded to four on two devices, not padded on one.
    odd = dataclasses.replace(
        tiny_cfg,
        sweep=dataclasses.replace(tiny_cfg.sweep, seeds=3),
        grid=grid_world.GridSection(horizons=(3,), hidden=(5,), train_logs=(1,)),
    )
    plan = grid_world.make_plan(odd)
    one = Program(grid_world, plan, ["map"] * len(plan.groups), devices=jax.devices()[:1])
    two = Program(grid_world, plan, ["map"] * len(plan.groups))
    states, first = two.chunk(two.init(), 0)
    host = two.to_host(states)
    assert all(leaf.shape[0] == 3 for leaf in jax.tree.leaves(host))
    _, second = one.chunk(one.to_device(host), one.evals_per_chunk)
    states, expect_first = one.chunk(one.init(), 0)
    _, expect_second = one.chunk(states, one.evals_per_chunk)
    for got, want in zip(first + second, expect_first + expect_second):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_auto_chunks_divide_each_devices_share(tiny_cfg, monkeypatch):
    from jaxloc.runtime import program

    cfg = dataclasses.replace(tiny_cfg, sweep=dataclasses.replace(tiny_cfg.sweep, seeds=6))
    plan = grid_world.make_plan(cfg)  # groups of 12 experiments: 6 per device on 2 devices
    state = grid_world.init(
        plan.groups[-1].static, jax.tree.map(lambda c: c[0], plan.groups[-1].rows), plan.data
    )
    state_bytes = sum(leaf.nbytes for leaf in jax.tree.leaves(state))
    monkeypatch.setattr(program, "CPU_CACHE_BUDGET", 4 * state_bytes)  # room for 4
    strategies = program.auto_strategies(grid_world, plan, "cpu", n_devices=2)
    assert strategies[-1] == "chunk3"  # 4 would leave a remainder of 2
    # One device: 6 experiments with 1 training log, then 6 with 2; a chunk of 4 would mix them.
    assert program.auto_strategies(grid_world, plan, "cpu", n_devices=1)[-1] == "chunk3"
    unsorted = dataclasses.replace(
        plan, groups=tuple(dataclasses.replace(g, cost_column=None) for g in plan.groups)
    )
    assert program.auto_strategies(grid_world, unsorted, "cpu", n_devices=1)[-1] == "chunk4"
    assert program.auto_strategies(grid_world, plan, "gpu") == ["vmap"] * len(plan.groups)


def test_auto_pads_batches_of_narrow_networks_to_whole_vectors(tiny_cfg):
    from jaxloc.runtime import program

    # One group per hidden size of 30 experiments (one training-log count): 15 per device.
    cfg = dataclasses.replace(
        tiny_cfg,
        sweep=dataclasses.replace(tiny_cfg.sweep, seeds=30),
        grid=grid_world.GridSection(horizons=(1,), hidden=(20, 40), train_logs=(1,)),
    )
    plan = grid_world.make_plan(cfg)
    assert [g.static.hidden for g in plan.groups] == [20, 40]
    assert program.auto_strategies(grid_world, plan, "cpu", n_devices=2) == ["vmap+1", "vmap"]
    assert program.auto_strategies(grid_world, plan, "cpu", n_devices=1) == ["vmap", "chunk15"]
    narrow = plan.groups[0]
    # Up to the next multiple of 8 where that adds at most one copy per 7 experiments.
    assert [program.vector_padding(narrow, k) for k in (1, 5, 6, 7, 8, 12, 13, 14, 15, 16, 17)] == [
        0,
        0,
        0,
        1,
        0,
        0,
        0,
        2,
        1,
        0,
        0,
    ]


def test_padded_chunks_must_divide_each_devices_share(tiny_cfg):
    plan = grid_world.make_plan(tiny_cfg)  # groups of 4 experiments: 2 per device
    with pytest.raises(ValueError, match="chunks of 3 do not divide the 2 experiments"):
        Program(grid_world, plan, ["chunk3+1"] * len(plan.groups))
    for bad in ("map+1", "vmap+0", "chunk0", "chunk2+", "vmap1"):
        with pytest.raises(ValueError, match="unknown batch strategy"):
            parse_strategy(bad)
    assert parse_strategy("chunk15+1") == ("chunk", 15, 1)
    assert parse_strategy("vmap") == ("vmap", 0, 0)


def test_devices_get_strided_shares_of_equal_cost():
    from jaxloc.runtime import program
    from jaxloc.runtime.plan import Group

    # 5 experiments on 2 devices: 0, 2, 4 | 1, 3 and the repeated last one.
    assert program.device_order(5, 2).tolist() == [0, 2, 4, 1, 3, 4]
    logs = np.repeat(np.array([1, 10, 100], np.int32), 4)  # runs of 4, as a plan orders them
    group = Group(name="g", static=None, rows={"train_logs": logs}, cost_column="train_logs")
    dealt = logs[program.device_order(12, 2)].reshape(2, 6)
    assert dealt.tolist() == [[1, 1, 10, 10, 100, 100]] * 2  # the same mix on each device
    assert program.uniform_span(group, 2) == 2 and program.uniform_span(group, 1) == 4
