"""benchmarks/scaling.py --quick: runs, writes every sweep with positive finite times, and
its ratios to linear, bends and two-device efficiency agree with its own times (recomputed
here; no timing thresholds).

The script runs as a subprocess: it sets its own device count before JAX starts.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "scaling.py"
TIMEOUT_S = 300


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("scaling")
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert proc.returncode == 0, f"scaling --quick failed:\n{proc.stdout}\n{proc.stderr}"
    markdown = (out / "scaling.md").read_text()
    for heading in ("## Batch", "## Log length", "## Hidden size", "## Devices"):
        assert heading in markdown
    assert markdown.count("Bend: ") == 3
    return json.loads((out / "scaling.json").read_text())


def positive(value) -> bool:
    return isinstance(value, int | float) and math.isfinite(value) and value > 0


def test_header(result):
    assert "benchmarks/scaling.py" in result["command"] and "--quick" in result["command"]
    assert len(result["machine"]["devices"]) == 2
    assert result["settings"]["smoke"] is True
    assert set(result["sweeps"]) == {"batch", "length", "hidden", "devices"}


def test_points_have_positive_times(result):
    s = result["settings"]
    expected = {
        "batch": s["batches"],
        "length": s["lengths"],
        "hidden": s["hiddens"],
        "devices": [1, 2],
    }
    for name, sweep in result["sweeps"].items():
        assert [p[name] for p in sweep["points"]] == list(expected[name])
        for p in sweep["points"]:
            for key in (
                "compile_seconds",
                "first_run_seconds",
                "seconds_per_pass",
                "us_per_experiment_step",
            ):
                assert positive(p[key]), (name, key)
            assert len(p["run_seconds"]) == s["repeats"]
            assert all(positive(t) for t in p["run_seconds"])
            best = min(p["run_seconds"])
            assert math.isclose(p["seconds_per_pass"], best / p["passes"], rel_tol=1e-9)
            steps = p["batch"] * p["passes"] * (p["length"] - 1)
            assert math.isclose(p["us_per_experiment_step"], 1e6 * best / steps, rel_tol=1e-9)
            assert math.isfinite(p["final_pass_mean_loss"])
        assert sweep["bend_note"]


@pytest.mark.parametrize(
    "name,size",
    [
        ("batch", lambda p: p["batch"]),
        ("length", lambda p: p["length"] - 1),
        ("hidden", lambda p: p["hidden"]),
    ],
)
def test_ratios_and_bend_follow_the_times(result, name, size):
    points = result["sweeps"][name]["points"]
    x0, t0 = size(points[0]), points[0]["seconds_per_pass"]
    ratios = [p["seconds_per_pass"] / (size(p) / x0 * t0) for p in points]
    for p, ratio in zip(points, ratios, strict=True):
        assert math.isclose(p["ratio_to_linear"], ratio, rel_tol=1e-9)
    threshold = 1 + result["settings"]["bend_threshold"]
    bend = next(
        (points[i][name] for i in range(1, len(points)) if ratios[i] > threshold * min(ratios[:i])),
        None,
    )
    assert result["sweeps"][name]["bend_at"] == bend
    assert (bend is None) == result["sweeps"][name]["bend_note"].startswith("no bend")


def test_device_efficiency_follows_the_times(result):
    sweep = result["sweeps"]["devices"]
    one, two = sweep["points"]
    assert (one["devices"], two["devices"]) == (1, 2)
    assert one["batch"] == two["batch"] == result["settings"]["device_batch"]
    assert math.isclose(
        sweep["two_device_efficiency"],
        one["seconds_per_pass"] / (2 * two["seconds_per_pass"]),
        rel_tol=1e-9,
    )
    # Not a timing: the sharded program trains the same experiments as the unsharded one.
    assert sweep["final_loss_abs_difference"] < 1e-4
