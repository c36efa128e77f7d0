"""How far apart the metrics of two runs of the same sweep are: bit for bit, in absolute
terms, and against the spread over seeds.

    python benchmarks/compare_runs.py RUN_A RUN_B --out DIR [--name NAME]

Both runs are sweep output folders (`python -m jaxloc.sweep ... --out RUN`) of the same
configuration: their `metrics.npz` must hold the same experiments, evaluations and
metrics. Per metric the report gives:

* *bit-equal*: the share of the `experiments x evaluations` values that are bit for bit
  the same in both runs, and the largest absolute difference;
* at the last evaluation, per configuration, the difference of the means over seeds
  against its standard error, `z = (mean_b - mean_a) / sqrt(var_a / n_a + var_b / n_b)`
  over the finite values: the largest `|z|` over configurations and how many exceed 2.
  Two runs whose training differs only in float32 rounding should give `|z|` no larger
  than two sets of independent seeds would (above 2 in about 1 configuration in 20), or
  0 where the rounding changed nothing. Configurations without spread (no variation over
  seeds in either run, or fewer than two finite values) are counted apart.

Where both runs have a `control.json` (the sonar sweep: control runs of one network per
seed), the same for each per-seed control value: both runs' totals over seeds and `z` of
the per-seed means.

Writes `NAME.json` and `NAME.md` (default `compare_runs`) under `--out`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import common
import numpy as np

KEYS = ("metrics", "metric_names", "passes", "config_id")


def load(run: Path) -> dict:
    path = run / "metrics.npz"
    if not path.is_file():
        common.fail(f"{path} does not exist (is {run} a sweep output folder?)")
    with np.load(path) as data:
        missing = [k for k in KEYS if k not in data.files]
        if missing:
            common.fail(f"{path} lacks {', '.join(missing)}")
        return {k: data[k] for k in KEYS}


def z_score(fa: np.ndarray, fb: np.ndarray) -> float | None:
    """`|mean_b - mean_a|` over its standard error; None without spread (see above)."""
    fa, fb = fa[np.isfinite(fa)], fb[np.isfinite(fb)]
    if min(len(fa), len(fb)) < 2:
        return None
    se = np.sqrt(fa.var(ddof=1) / len(fa) + fb.var(ddof=1) / len(fb))
    return None if se == 0 else float(abs(fb.mean() - fa.mean()) / se)


def compare_control(a: dict, b: dict) -> list[dict]:
    """One row per numeric per-seed value of two `control.json`."""
    seeds_a, seeds_b = a["per_seed"], b["per_seed"]
    if [s["seed"] for s in seeds_a] != [s["seed"] for s in seeds_b]:
        common.fail("the runs' control.json hold different seeds")
    rows = []
    for key, value in seeds_a[0].items():
        if key == "seed" or not isinstance(value, int | float):
            continue
        va = np.array([s[key] for s in seeds_a], np.float64)
        vb = np.array([s[key] for s in seeds_b], np.float64)
        z = z_score(va, vb)
        rows.append(
            {
                "value": key,
                "total_a": float(va.sum()),
                "total_b": float(vb.sum()),
                "abs_z": 0.0 if z is None and np.array_equal(va, vb) else z,
            }
        )
    return rows


def compare(a: dict, b: dict) -> list[dict]:
    """One row per metric (see the module docstring)."""
    for key in ("metric_names", "passes", "config_id"):
        if a[key].shape != b[key].shape or not np.array_equal(a[key], b[key]):
            common.fail(f"the runs differ in {key}: not the same sweep")
    if a["metrics"].shape != b["metrics"].shape:
        common.fail(f"metrics shapes differ: {a['metrics'].shape} and {b['metrics'].shape}")
    configs = np.unique(a["config_id"])
    rows = []
    for m, name in enumerate(a["metric_names"]):
        va, vb = a["metrics"][:, :, m], b["metrics"][:, :, m]
        both_nan = np.isnan(va) & np.isnan(vb)
        equal = (va == vb) | both_nan
        diff = np.where(both_nan, 0.0, np.abs(va.astype(np.float64) - vb))
        z = [
            z_score(
                va[a["config_id"] == c, -1].astype(np.float64),
                vb[b["config_id"] == c, -1].astype(np.float64),
            )
            for c in configs
        ]
        no_spread = sum(v is None for v in z)
        z = [v for v in z if v is not None]
        rows.append(
            {
                "metric": str(name),
                "bit_equal_share": float(equal.mean()),
                "max_abs_difference": float(np.nanmax(diff)),
                "max_abs_z_last_evaluation": float(max(z)) if z else 0.0,
                "configs_with_z_above_2": int(sum(v > 2 for v in z)),
                "configs_without_spread": no_spread,
                "configs": len(configs),
            }
        )
    return rows


def to_markdown(result: dict, info: dict, command: str) -> str:
    headers = [
        "metric",
        "bit-equal share",
        "max abs difference",
        "max abs z (last evaluation)",
        "configs with abs z > 2",
        "configs without spread",
    ]
    rows = [
        [
            r["metric"],
            r["bit_equal_share"],
            r["max_abs_difference"],
            r["max_abs_z_last_evaluation"],
            f"{r['configs_with_z_above_2']} of {r['configs']}",
            r["configs_without_spread"],
        ]
        for r in result["results"]
    ]
    return "\n".join(
        [
            "# Two runs of a sweep compared\n",
            common.machine_markdown(info, command),
            f"Runs: A = `{result['run_a']}` (commit {result['commit_a']}), B = `{result['run_b']}`"
            f" (commit {result['commit_b']}).\n",
            f"Method: {' '.join(__doc__.split(chr(10) * 2, 2)[2].split())}\n",
            common.markdown_table(headers, rows),
            *control_markdown(result.get("control")),
        ]
    )


def control_markdown(rows: list[dict] | None) -> list[str]:
    if rows is None:
        return []
    table = [
        [r["value"], r["total_a"], r["total_b"], "no spread" if r["abs_z"] is None else r["abs_z"]]
        for r in rows
    ]
    return [
        "Control (`control.json`), per-seed values:\n",
        common.markdown_table(["value", "total A", "total B", "abs z of the seeds' means"], table),
    ]


def run_commit(run: Path) -> str:
    provenance = run / "provenance.json"
    if provenance.is_file():
        return json.loads(provenance.read_text()).get("git_commit", "unknown")
    return "unknown"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_a", type=Path)
    parser.add_argument("run_b", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--name", default="compare_runs", help="file name of the report")
    args = parser.parse_args(argv)
    a, b = load(args.run_a), load(args.run_b)
    compared = compare(a, b)  # runs that cannot be compared are refused before --out is made
    controls = [run / "control.json" for run in (args.run_a, args.run_b)]
    control = (
        compare_control(*(json.loads(p.read_text()) for p in controls))
        if all(path.is_file() for path in controls)
        else None
    )
    out = common.output_folder(args.out, smoke=False)

    def benchmark() -> dict:
        result = {
            "run_a": str(args.run_a),
            "run_b": str(args.run_b),
            "commit_a": run_commit(args.run_a),
            "commit_b": run_commit(args.run_b),
            "results": compared,
        }
        if control is not None:
            result["control"] = control
        return result

    return common.run_and_write(args.name, out, benchmark, to_markdown)


if __name__ == "__main__":
    sys.exit(main())
