"""benchmarks/compare_runs.py on made-up runs with known answers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "compare_runs.py"
SEEDS = 4


def write_run(folder: Path, metrics: np.ndarray, names=("test", "control")) -> Path:
    folder.mkdir()
    n_configs = metrics.shape[0] // SEEDS
    np.savez(
        folder / "metrics.npz",
        metrics=metrics,
        metric_names=np.array(names),
        passes=np.arange(1, metrics.shape[1] + 1) * 10,
        config_id=np.repeat(np.arange(n_configs), SEEDS).astype(np.int32),
    )
    return folder


def compare(a: Path, b: Path, out: Path) -> tuple[subprocess.CompletedProcess, dict | None]:
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(a), str(b), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    report = out / "compare_runs.json"
    return proc, json.loads(report.read_text()) if report.exists() else None


@pytest.fixture
def base() -> np.ndarray:
    """2 configurations x 4 seeds, 3 evaluations, 2 metrics; the last evaluation's seeds
    of configuration 0 are 1, 2, 3, 4 (variance 5/3) and those of configuration 1 are all
    7 (no spread)."""
    metrics = np.zeros((2 * SEEDS, 3, 2), np.float32)
    metrics[:SEEDS, -1, :] = np.arange(1, SEEDS + 1)[:, None]
    metrics[SEEDS:, -1, :] = 7.0
    return metrics


def test_identical_runs_are_bit_equal(tmp_path, base):
    a, b = write_run(tmp_path / "a", base), write_run(tmp_path / "b", base.copy())
    proc, report = compare(a, b, tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    for row in report["results"]:
        assert row["bit_equal_share"] == 1.0
        assert row["max_abs_difference"] == 0.0
        assert row["max_abs_z_last_evaluation"] == 0.0
        assert row["configs_without_spread"] == 1  # configuration 1


def test_a_shifted_configuration_gives_its_z(tmp_path, base):
    shifted = base.copy()
    shifted[:SEEDS, -1, 0] += 1.0  # configuration 0, metric "test", last evaluation
    a, b = write_run(tmp_path / "a", base), write_run(tmp_path / "b", shifted)
    proc, report = compare(a, b, tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    test, control = report["results"]
    # 4 of the 24 "test" values changed; z = 1 / sqrt(2 * (5/3) / 4).
    assert test["bit_equal_share"] == pytest.approx(20 / 24)
    assert test["max_abs_difference"] == pytest.approx(1.0)
    assert test["max_abs_z_last_evaluation"] == pytest.approx(1 / np.sqrt(2 * (5 / 3) / 4))
    assert test["configs_with_z_above_2"] == 0
    assert control["bit_equal_share"] == 1.0


def test_runs_of_different_sweeps_are_refused(tmp_path, base):
    a = write_run(tmp_path / "a", base)
    b = write_run(tmp_path / "b", base[:, :2])  # one evaluation fewer
    proc, report = compare(a, b, tmp_path / "out")
    assert proc.returncode == 2 and report is None and not (tmp_path / "out").exists()
    assert "passes" in proc.stderr


def test_a_folder_without_metrics_is_named(tmp_path, base):
    a = write_run(tmp_path / "a", base)
    (tmp_path / "empty").mkdir()
    proc, report = compare(a, tmp_path / "empty", tmp_path / "out")
    assert proc.returncode == 2 and report is None
    assert "empty/metrics.npz does not exist" in proc.stderr


def write_control(run: Path, arrivals: list[int]) -> None:
    per_seed = [{"seed": s, "arrivals": n, "collisions": 5} for s, n in enumerate(arrivals)]
    (run / "control.json").write_text(json.dumps({"per_seed": per_seed}))


def test_control_values_are_compared_over_seeds(tmp_path, base):
    a, b = write_run(tmp_path / "a", base), write_run(tmp_path / "b", base.copy())
    write_control(a, [1, 2, 3, 4])
    write_control(b, [2, 3, 4, 5])
    proc, report = compare(a, b, tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    arrivals, collisions = report["control"]
    assert (arrivals["total_a"], arrivals["total_b"]) == (10, 14)
    assert arrivals["abs_z"] == pytest.approx(1 / np.sqrt(2 * (5 / 3) / 4))
    assert collisions["abs_z"] == 0.0  # equal in both runs, no spread
    assert "abs z of the seeds' means" in (tmp_path / "out" / "compare_runs.md").read_text()
