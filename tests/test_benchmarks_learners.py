"""benchmarks/learners.py: its operation counts are the hand-computed ones, and its smoke
mode runs and writes JSON of the expected structure with positive numbers (no timing
thresholds)."""

from __future__ import annotations

import json

from bench_helpers import load_benchmark, positive

from jaxloc.learners.ppo import PPOConfig

bench = load_benchmark("learners")


def test_dense_flops_count_two_per_multiply_add():
    assert bench.dense_flops((3, 4, 2)) == 2 * (3 * 4 + 4 * 2)


def test_ppo_step_flops_of_the_sweep_shapes():
    # 80 hidden units, 10 steps: the observation is 3 sensors + 4 commands + 80 hidden.
    flops = bench.ppo_step_flops(PPOConfig(hidden=(64, 64), update_epochs=4), 80, 10)
    actor = 87 * 64 + 64 * 64 + 64 * 4
    critic = 87 * 64 + 64 * 64 + 64 * 1
    assert flops["mlps"] == 2 * (actor + critic) * (1 + 3 * 4)
    assert flops["network"] == 2 * (87 * 80 + 80 * 10 * 7)


def test_smoke_mode_writes_a_result(tmp_path):
    assert bench.main(["--smoke", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "learners.json").read_text())
    assert (tmp_path / "learners.md").read_text().count("|") > 20
    for key in ("cpu", "cores", "jax", "devices", "date", "git_commit"):
        assert result["machine"][key], key
    assert set(result["programs"]) == {"world", "task", "ppo", "dqn"}
    for name, row in result["programs"].items():
        assert positive(row["env_steps_per_s"]) and positive(row["compile_s"]), name
    for name, row in result["matmuls"].items():
        assert positive(row["flop_per_s"]) and row["matmuls"] >= 1, name
    flops = result["ppo_flops"]
    assert positive(flops["achieved_flop_per_s"]) and positive(flops["ceiling_env_steps_per_s"])
