"""benchmarks/train_step.py (both worlds), two_devices.py, sweep.py, profile.py and
evaluation.py:
their smoke modes run and write JSON of the expected structure with positive finite numbers
(no timing thresholds).

The scripts run in the test process, which has the two CPU devices they ask for, so they
share its imports and its compiled programs; profile.py (one device) and two_devices.py
(worker processes that import their parent's main module) run as subprocesses beside them.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from bench_helpers import load_benchmark, positive

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS = REPO / "benchmarks"
# A guard against a hang, not a timing: on a slow, shared 2-core machine one smoke run
# spent 95 s compiling.
TIMEOUT_S = 900


SMOKE_RUNS = (
    ("sweep", "sweep", ["--repeats", "2"]),
    ("sweep_fused", "sweep", ["--fused-only", "--name", "sweep_fused"]),
    ("evaluation", "evaluation", []),
    ("train_step", "train_step", []),
    ("train_step_sonar", "train_step", ["--world", "sonar"]),
    (
        "train_step_one_device",
        "train_step",
        ["--devices", "1", "--seeds", "3", "--strategies", "vmap"],
    ),
)
# Each in a fresh process, one at a time beside the others.
SUBPROCESS_RUNS = (("two_devices", "two_devices", []), ("profile", "profile", []))


def run_smoke(script: str, out: Path, extra: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(BENCHMARKS / f"{script}.py"), "--smoke", "--out", str(out), *extra],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=TIMEOUT_S,
    )


def run_smoke_here(script: str, out: Path, extra: list[str]) -> int:
    """`benchmarks/SCRIPT.py --smoke` in this process, its command line as the shell's."""
    argv = ["--smoke", "--out", str(out), *extra]
    saved = sys.argv
    sys.argv = [f"benchmarks/{script}.py", *argv]
    try:
        return load_benchmark(script).main(argv)
    finally:
        sys.argv = saved


def read_result(name: str, out: Path) -> dict:
    # Each run writes one result into its own folder (train_step's is named by world).
    (markdown,), (result,) = out.glob("*.md"), out.glob("*.json")
    assert markdown.read_text().count("|") > 10, name
    return json.loads(result.read_text())


@pytest.fixture(scope="module")
def smoke_results(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """Run the smoke modes; `{result name: (out folder, JSON)}`."""
    outs = {name: tmp_path_factory.mktemp(name) for name, _, _ in SMOKE_RUNS + SUBPROCESS_RUNS}
    with ThreadPoolExecutor(max_workers=1) as pool:
        apart = {
            name: pool.submit(run_smoke, script, outs[name], extra)
            for name, script, extra in SUBPROCESS_RUNS
        }
        for name, script, extra in SMOKE_RUNS:
            assert run_smoke_here(script, outs[name], extra) == 0, f"{name} --smoke failed"
    for name, future in apart.items():
        proc = future.result()
        assert proc.returncode == 0, f"{name} --smoke failed:\n{proc.stdout}"
    return {name: (out, read_result(name, out)) for name, out in outs.items()}


def check_header(result: dict, script: str) -> None:
    assert f"benchmarks/{script}.py" in result["command"] and "--smoke" in result["command"]
    machine = result["machine"]
    for key in ("cpu", "cores", "jax", "devices", "date", "git_commit"):
        assert machine[key], key
    assert len(machine["devices"]) == 2
    assert result["settings"]["smoke"] is True


@pytest.mark.parametrize("name", ["train_step", "train_step_sonar"])
def test_train_step_smoke(smoke_results, name):
    _, result = smoke_results[name]
    check_header(result, "train_step")
    assert (
        result["settings"]["world"]
        == {"train_step": "grid_world", "train_step_sonar": "sonar"}[name]
    )
    strategies = result["settings"]["strategies"]
    assert len(result["results"]) == len(strategies) * len(result["numpy"])
    for row in result["results"]:
        assert row["strategy"] in strategies
        assert set(row["devices"]) == {"1", "2"}
        for timing in row["devices"].values():
            for key in (
                "compile_seconds",
                "first_run_seconds",
                "us_per_step",
                "us_per_step_median",
            ):
                assert positive(timing[key]), key
            assert timing["run_seconds"] and all(positive(t) for t in timing["run_seconds"])
            assert all(positive(s) for s in timing["experiment_steps_per_run"])
            assert 0 < timing["cores_busy"] <= os.cpu_count() + 0.5  # slack: clock steps
        assert positive(row["two_device_efficiency"])
        # The fingerprint tells programs apart: `map` loops where `vmap` batches.
        same = {c: t["same_program_as_vmap"] for c, t in row["devices"].items()}
        if row["strategy"] == "vmap":
            assert same == {"1": True, "2": True}
        if row["strategy"] == "map":
            assert same["1"] is False
    for ref in result["numpy"]:
        assert positive(ref["float32_us_per_step"]) and positive(ref["float64_us_per_step"])
    for entry in result["summary"]:
        for count in ("1", "2"):
            best = entry[f"best_{count}_device"]
            assert best["strategy"] in strategies
            assert positive(best["us_per_step"]) and positive(best["speedup_vs_numpy_float64"])
        assert math.isclose(
            entry["best_two_device_efficiency"],
            entry["best_1_device"]["us_per_step"] / (2 * entry["best_2_device"]["us_per_step"]),
        )
        one_core = entry["one_core"]
        busy = {
            r["strategy"]: r["devices"]["1"]["cores_busy"]
            for r in result["results"]
            if (r["hidden"], r["horizon"]) == (entry["hidden"], entry["horizon"])
        }
        if one_core is None:
            assert min(busy.values()) > 1.3
        else:  # the efficiency taken apart: scaling / threads gain
            assert busy[one_core["strategy"]] <= 1.3 and one_core["threads_gain"] >= 1.0
            assert math.isclose(
                entry["best_two_device_efficiency"], one_core["scaling"] / one_core["threads_gain"]
            )
        auto = entry["auto"]
        assert auto["devices"] == 2
        assert (
            auto["strategy"]
            == result["settings"]["auto_strategy"][f"{entry['hidden']}x{entry['horizon']}"]
        )
        if auto["strategy"] in strategies:
            assert auto["over_best"] >= 1.0  # the best is the fastest timed strategy


def test_train_step_one_device_smoke(smoke_results):
    _, result = smoke_results["train_step_one_device"]
    assert result["settings"]["device_counts"] == [1]
    # `--seeds 3` holds beside `--smoke` (3 seeds x 3 training-log counts).
    assert result["settings"]["experiments_per_shape"] == 9
    for row in result["results"]:
        assert set(row["devices"]) == {"1"} and "two_device_efficiency" not in row
    for entry in result["summary"]:
        assert "best_2_device" not in entry and "best_two_device_efficiency" not in entry
        assert entry["auto"]["devices"] == 1
        if entry["auto"]["us_per_step"] is not None:
            assert math.isclose(
                entry["auto"]["over_best"],
                entry["auto"]["us_per_step"] / entry["best_1_device"]["us_per_step"],
            )


def test_two_devices_smoke(smoke_results):
    _, result = smoke_results["two_devices"]
    check_header(result, "two_devices")
    repeats = result["settings"]["repeats"]
    for row in result["results"]:
        runs, best = row["run_seconds"], row["best_seconds"]
        assert set(runs) == {
            "whole",
            "sharded",
            "half0_alone",
            "half1_alone",
            "half0_at_once",
            "half1_at_once",
        }
        assert all(
            len(times) == repeats and all(positive(t) for t in times) for times in runs.values()
        )
        assert best["whole"] == min(runs["whole"]) and best["sharded"] == min(runs["sharded"])
        assert best["halves_in_turn"] == min(runs["half0_alone"]) + min(runs["half1_alone"])
        # The halves at once take as long as the later of the two in their best round.
        assert best["halves_at_once"] == min(map(max, runs["half0_at_once"], runs["half1_at_once"]))
        assert math.isclose(row["efficiency"], best["whole"] / (2 * best["sharded"]))
        assert math.isclose(math.prod(row["factors"].values()), row["efficiency"])


def test_sweep_smoke(smoke_results):
    _, result = smoke_results["sweep"]
    check_header(result, "sweep")
    variants = {v["name"]: v for v in result["variants"]}
    assert set(variants) == {"fused", "per_configuration", "padded_vmap"}
    assert variants["fused"]["programs"] == 1
    assert variants["per_configuration"]["programs"] == result["settings"]["configurations"]
    for variant in variants.values():
        assert variant["experiments"] == result["settings"]["experiments"]
        for key in (
            "setup_seconds",
            "compile_seconds",
            "run_seconds",
            "total_seconds",
            "experiment_passes_per_second",
            "end_to_end_experiment_passes_per_second",
        ):
            assert positive(variant[key]), key
        # Not a timing: every variant computes the same sweep as the fused program.
        assert variant["max_abs_difference_vs_fused"]["errors"] < 1e-4
        runs = variant["run_seconds_each_repeat"]
        assert len(runs) == 2 and variant["run_seconds"] == min(runs)
    ratio = result["fused_over_best_alternative"]
    assert positive(ratio["run_throughput"]) and positive(ratio["end_to_end_throughput"])
    best = variants[ratio["best_alternative"]]
    assert ratio["run_throughput_each_repeat"] == [
        b / f
        for f, b in zip(
            variants["fused"]["run_seconds_each_repeat"], best["run_seconds_each_repeat"]
        )
    ]


def test_sweep_fused_only_smoke(smoke_results):
    _, result = smoke_results["sweep_fused"]
    assert [v["name"] for v in result["variants"]] == ["fused"]
    assert positive(result["variants"][0]["experiment_passes_per_second"])
    assert result["fused_over_best_alternative"] is None


def test_evaluation_smoke(smoke_results):
    _, result = smoke_results["evaluation"]
    check_header(result, "evaluation")
    parts = {p["part"]: p for p in result["parts"]}
    assert list(parts) == ["training", "train_error", "eval_set_errors", "control", "block"]
    for part in parts.values():
        assert positive(part["compile_seconds"]) and positive(part["seconds"])
        assert len(part["strategies"]) == len(result["settings"]["groups"])
    for part in parts.values():
        assert math.isclose(
            part["fraction_of_block"], part["seconds"] / parts["block"]["seconds"], rel_tol=1e-3
        )


def test_evaluation_needs_a_finished_run(tmp_path, capsys):
    argv = ["--run", str(tmp_path / "none"), "--out", str(tmp_path / "out")]
    code, _, err = run_in_process("evaluation", argv, capsys)
    assert code == 2 and "error:" in err
    assert not (tmp_path / "out").exists()


def run_in_process(script: str, argv: list[str], capsys) -> tuple[int, str, str]:
    """`benchmarks/SCRIPT.py ARGV` in this process (a refusal needs no fresh JAX):
    `(exit code, stdout, stderr)`."""
    try:
        code = load_benchmark(script).main(argv)
    except SystemExit as stop:  # argparse's refusal
        code = stop.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize(
    "script, option",
    [
        ("scaling", "--repeats"),
        ("train_step", "--passes"),
        ("sweep", "--seeds"),
        ("envs", "--numpy-batch"),
    ],
)
def test_a_count_below_one_is_refused_before_any_work(script, option, tmp_path, capsys):
    code, _, err = run_in_process(script, [option, "0", "--out", str(tmp_path / "out")], capsys)
    assert code == 2, err
    assert f"argument {option}: must be at least 1, got 0" in err
    assert not (tmp_path / "out").exists()


# Smoke batches: train_step 6 experiments a device, sweep's padded group 2.
@pytest.mark.parametrize(
    "script, option, strategy",
    [("train_step", "--strategies", "chunk4+1"), ("sweep", "--padded-strategies", "chunk3+1")],
)
def test_a_padded_chunk_that_does_not_divide_is_refused_before_compiling(
    script, option, strategy, tmp_path, capsys
):
    (tmp_path / "out").mkdir()
    argv = ["--smoke", option, strategy, "--out", str(tmp_path / "out")]
    code, out, err = run_in_process(script, argv, capsys)
    k = strategy[len("chunk") : -len("+1")]
    assert code == 2, err
    assert f"error: {option}: {strategy}: chunks of {k} do not divide" in err
    assert "compiled" not in out  # sweep.py reports each variant it compiles
    assert not any((tmp_path / "out").iterdir())


def test_smoke_never_writes_into_results(tmp_path):
    common = load_benchmark("common")
    with pytest.raises(SystemExit):
        common.output_folder(REPO / "results" / "benchmarks", smoke=True)
    assert common.output_folder(tmp_path / "bench", smoke=True) == (tmp_path / "bench").resolve()
    (tmp_path / "file").write_text("precious")
    with pytest.raises(SystemExit) as refused:
        common.output_folder(tmp_path / "file" / "out", smoke=False)
    assert refused.value.code == 2 and (tmp_path / "file").read_text() == "precious"


def test_the_device_count_is_fixed_once_jax_is_imported():
    import jax

    common = load_benchmark("common")  # the test process has imported JAX (conftest sets the count)
    count = len(jax.devices("cpu"))
    common.force_cpu_devices(count)  # already so: nothing to do
    with pytest.raises(RuntimeError, match="before jax is imported"):
        common.force_cpu_devices(count + 1)
    flag = f"--xla_force_host_platform_device_count={count}"
    assert flag in os.environ["XLA_FLAGS"].split()


def test_profile_smoke(smoke_results):
    _, result = smoke_results["profile"]
    assert "benchmarks/profile.py" in result["command"] and "--smoke" in result["command"]
    assert result["settings"]["smoke"] is True
    rates = result["machine_rates"]
    assert positive(rates["per_kernel_us"]) and positive(rates["matmul_gflops"])
    rows = result["results"]
    assert {r["batch"] for r in rows} == {1, rows[0]["auto_batch"], 4}  # the group has 4
    assert {r["trip_count"] for r in rows} == {"per-experiment", "shared"}
    for row in rows:
        n_in, hidden, horizon = row["n_in"], row["hidden"], row["horizon"]
        # Known answer: every weight and bias of an Elman network, as current and previous
        # weights read and new ones written (12 bytes each).
        output = (hidden + 1) * horizon * n_in
        params = n_in * hidden + hidden * hidden + hidden + output
        assert row["parameters"] == params
        assert row["traffic_bytes_per_step"] == 12 * params
        assert row["kernels_per_step"] >= 3  # at least the forward, backward and update
        # The step's dots alone: three forward, one backward (2 flops per multiply-add).
        out = horizon * n_in
        assert row["flops_per_step"] >= 2 * (n_in * hidden + hidden**2 + 2 * hidden * out)
        for key in (
            "us_per_step",
            "flops_per_step",
            "achieved_gb_s",
            "stream_gb_s",
            "traffic_share",
            "kernel_share",
        ):
            assert positive(row[key]), key
