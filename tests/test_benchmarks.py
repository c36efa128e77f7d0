"""benchmarks/train_step.py and benchmarks/sweep.py: their smoke modes run and write JSON of
the expected structure with positive finite numbers (no timing thresholds).

Both scripts run as subprocesses (they set their own device count before JAX starts),
side by side so the test takes about as long as the slower one.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS = REPO / "benchmarks"
TIMEOUT_S = 300


def _load_common():
    spec = importlib.util.spec_from_file_location("bench_common", BENCHMARKS / "common.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def smoke_results(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """Run both smoke modes at once; `{name: (out folder, parsed JSON)}`."""
    runs = {}
    for name in ("train_step", "sweep"):
        out = tmp_path_factory.mktemp(name)
        proc = subprocess.Popen([sys.executable, str(BENCHMARKS / f"{name}.py"), "--smoke",
                                 "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        runs[name] = (out, proc)
    results = {}
    for name, (out, proc) in runs.items():
        log, _ = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 0, f"{name} --smoke failed:\n{log}"
        assert (out / f"{name}.md").read_text().count("|") > 10
        results[name] = (out, json.loads((out / f"{name}.json").read_text()))
    return results


def positive(value) -> bool:
    return isinstance(value, int | float) and math.isfinite(value) and value > 0


def check_header(result: dict, script: str) -> None:
    assert f"benchmarks/{script}.py" in result["command"] and "--smoke" in result["command"]
    machine = result["machine"]
    for key in ("cpu", "cores", "jax", "devices", "date", "git_commit"):
        assert machine[key], key
    assert len(machine["devices"]) == 2
    assert result["settings"]["smoke"] is True


def test_train_step_smoke(smoke_results):
    _, result = smoke_results["train_step"]
    check_header(result, "train_step")
    strategies = result["settings"]["strategies"]
    assert len(result["results"]) == len(strategies) * len(result["numpy"])
    for row in result["results"]:
        assert row["strategy"] in strategies
        assert set(row["devices"]) == {"1", "2"}
        for timing in row["devices"].values():
            for key in ("compile_seconds", "first_run_seconds", "us_per_step",
                        "us_per_step_median"):
                assert positive(timing[key]), key
            assert timing["run_seconds"] and all(positive(t) for t in timing["run_seconds"])
            assert all(positive(s) for s in timing["experiment_steps_per_run"])
        assert positive(row["two_device_efficiency"])
    for ref in result["numpy"]:
        assert positive(ref["float32_us_per_step"]) and positive(ref["float64_us_per_step"])
    for entry in result["summary"]:
        for count in ("1", "2"):
            best = entry[f"best_{count}_device"]
            assert best["strategy"] in strategies
            assert positive(best["us_per_step"]) and positive(best["speedup_vs_numpy_float64"])


def test_sweep_smoke(smoke_results):
    _, result = smoke_results["sweep"]
    check_header(result, "sweep")
    variants = {v["name"]: v for v in result["variants"]}
    assert set(variants) == {"fused", "per_configuration", "padded_vmap"}
    assert variants["fused"]["programs"] == 1
    assert variants["per_configuration"]["programs"] == result["settings"]["configurations"]
    for variant in variants.values():
        assert variant["experiments"] == result["settings"]["experiments"]
        for key in ("setup_seconds", "compile_seconds", "run_seconds", "total_seconds",
                    "experiment_passes_per_second", "end_to_end_experiment_passes_per_second"):
            assert positive(variant[key]), key
        # Not a timing: every variant computes the same sweep as the fused program.
        assert variant["max_abs_difference_vs_fused"]["errors"] < 1e-4
    ratio = result["fused_over_best_alternative"]
    assert positive(ratio["run_throughput"]) and positive(ratio["end_to_end_throughput"])


def test_smoke_never_writes_into_results(tmp_path):
    common = _load_common()
    with pytest.raises(SystemExit):
        common.output_folder(REPO / "results" / "benchmarks", smoke=True)
    assert common.output_folder(tmp_path / "bench", smoke=True) == (tmp_path / "bench").resolve()
