"""Q-learning, PPO, DQN and predictive control on the same grid-world networks (beyond
the thesis).

`python -m jaxloc.learner_comparison [--runs results] [--quick] [--out DIR] [--force]`
reads the finished runs of `grid_world_rl`, `grid_world_ppo` and `grid_world_dqn` in
`RUNS/NAME` (`RUNS/NAME/quick` with `--quick`; a missing one is left out, at least one is
needed) and the predictive control of the grid-world run they learned from. All must have
learned from the same run. It writes to `DIR` (default `RUNS/grid_world_learners`, with
`/quick`):

* `comparison.md`, `comparison.json`: per configuration, mean ± std over seeds of the
  final greedy completion and distance of each learner and of predictive control, the
  environment steps each agent trained on, and each run's wall time;
* `figures/comparison.png`: greedy completion against environment steps;
* `provenance.json`.

A learner's final values are those of its last evaluation: 100 greedy attempts for PPO
and DQN, the last epoch of 100 (greedy) episodes for Q-learning. Q-learning's environment
steps are the sum of its episodes' lengths.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

import numpy as np

from jaxloc.runtime import results
from jaxloc.runtime.cli import Parser, UsageError, check_out_folder

LEARNERS = {"grid_world_rl": "Q-learning", "grid_world_ppo": "PPO", "grid_world_dqn": "DQN"}
CONTROL = "predictive control"


def _key(c: dict, seed) -> tuple:
    return (int(c["hidden"]), int(c["train_logs"]), int(c["horizon"]), int(seed))


def curves(name: str, folder: Path) -> dict:
    """`{(hidden, train_logs, horizon, seed): {"steps", "completion", "distance"}}`, each
    `[n_evals]`, of one learner run."""
    arrays = results.load_metrics(folder)
    names = [str(n) for n in arrays["metric_names"]]
    confs = results.configurations_of(arrays)
    metrics = arrays["metrics"].astype(np.float64)
    if name == "grid_world_rl":  # episodes per epoch x mean episode length, summed
        epoch = np.diff(arrays["passes"], prepend=0)
        steps = np.cumsum(metrics[:, :, names.index("steps")] * epoch, axis=1)
    else:
        steps = metrics[:, :, names.index("env_steps")]
    return {
        _key(confs[cid], seed): {
            "steps": steps[i],
            "completion": metrics[i, :, names.index("completion")],
            "distance": metrics[i, :, names.index("distance")],
        }
        for i, (cid, seed) in enumerate(zip(arrays["config_id"], arrays["seed"]))
    }


def control_finals(folder: Path) -> dict:
    """`{(hidden, train_logs, horizon, seed): {"completion", "distance"}}`: predictive
    control at the last evaluation of the grid-world run in `folder`."""
    arrays = results.load_metrics(folder)
    names = [str(n) for n in arrays["metric_names"]]
    confs = results.configurations_of(arrays)
    m = arrays["metrics"]
    return {
        _key(confs[cid], seed): {
            "completion": float(m[i, -1, names.index("control_completion")]),
            "distance": float(m[i, -1, names.index("control_distance")]),
        }
        for i, (cid, seed) in enumerate(zip(arrays["config_id"], arrays["seed"]))
    }


def find_runs(runs: Path, quick: bool) -> dict[str, Path]:
    """The finished learner runs under `runs`, checked to share their source run."""
    found = {}
    for name in LEARNERS:
        folder = runs / name / "quick" if quick else runs / name
        if (folder / "metrics.npz").is_file():
            found[name] = folder
    if not found:
        wanted = ", ".join(str(runs / n / ("quick" if quick else "")) for n in LEARNERS)
        raise UsageError(f"no finished learner run in {wanted}")
    sources = {}
    for name, folder in found.items():
        source = results.read_provenance(folder).get("source")
        if not isinstance(source, dict) or "folder" not in source:
            raise UsageError(f"{folder}/provenance.json names no source run")
        sources[name] = (source["folder"], source.get("finished"))
    if len(set(sources.values())) > 1:
        listed = "; ".join(f"{n}: {s[0]} ({s[1]})" for n, s in sources.items())
        raise UsageError(f"the runs learned from different grid-world runs: {listed}")
    return found


def compare(found: dict[str, Path]) -> dict:
    """The comparison table (JSON-ready): per configuration, each method's final values."""
    first = next(iter(found.values()))  # find_runs checked they share their source
    source = Path(results.read_provenance(first)["source"]["folder"])
    control = control_finals(source)
    per_learner = {name: curves(name, folder) for name, folder in found.items()}
    keys = sorted(set.intersection(*(set(c) for c in per_learner.values())))
    configurations = sorted({k[:3] for k in keys})
    rows = []
    for hidden, logs, horizon in configurations:
        seeds = [k for k in keys if k[:3] == (hidden, logs, horizon)]
        row = {"hidden": hidden, "train_logs": logs, "horizon": horizon, "seeds": len(seeds)}
        methods = {}
        if all(k in control for k in seeds):
            methods[CONTROL] = {
                m: _mean_std([control[k][m] for k in seeds]) for m in ("completion", "distance")
            }
        for name, table in per_learner.items():
            methods[LEARNERS[name]] = {
                "completion": _mean_std([table[k]["completion"][-1] for k in seeds]),
                "distance": _mean_std([table[k]["distance"][-1] for k in seeds]),
                "env_steps": _mean_std([table[k]["steps"][-1] for k in seeds]),
            }
        rows.append({**row, "methods": methods})
    walls = {LEARNERS[n]: results.read_provenance(f).get("wall_seconds") for n, f in found.items()}
    return {
        "source": str(source),
        "runs": {LEARNERS[n]: str(f) for n, f in found.items()},
        "wall_seconds": walls,
        "configurations": rows,
    }


def _mean_std(values) -> list[float]:
    values = np.asarray(values, np.float64)
    return [float(values.mean()), float(values.std())]


def markdown(table: dict) -> str:
    methods = [CONTROL, *table["runs"]]
    present = [m for m in methods if any(m in r["methods"] for r in table["configurations"])]

    def cell(row, method, metric, scale=1.0, digits=1):
        value = row["methods"].get(method, {}).get(metric)
        if value is None:
            return "–"
        return f"{scale * value[0]:.{digits}f} ± {scale * value[1]:.{digits}f}"

    lines = [
        "# Learners on the prediction-error reward, on the same networks\n",
        f"Networks of `{table['source']}`; runs: "
        + ", ".join(f"{m} `{f}`" for m, f in table["runs"].items())
        + ". Final greedy values, mean ± std over seeds.\n",
    ]
    for title, metric, scale in (
        ("Completion (% of greedy attempts)", "completion", 100.0),
        ("Distance along the path (cells)", "distance", 1.0),
    ):
        lines += [f"## {title}\n", "| hidden | logs | seeds | " + " | ".join(present) + " |"]
        lines.append("|" + "---|" * (3 + len(present)))
        for r in table["configurations"]:
            cells = [cell(r, m, metric, scale) for m in present]
            lines.append(
                f"| {r['hidden']} | {r['train_logs']} | {r['seeds']} | " + " | ".join(cells) + " |"
            )
        lines.append("")
    learners = list(table["runs"])
    lines += [
        "## Cost\n",
        "| hidden | logs | " + " | ".join(f"{m} env steps" for m in learners) + " |",
    ]
    lines.append("|" + "---|" * (2 + len(learners)))
    for r in table["configurations"]:
        cells = [cell(r, m, "env_steps", 1e-6, 2) + " M" for m in learners]
        lines.append(f"| {r['hidden']} | {r['train_logs']} | " + " | ".join(cells) + " |")
    walls = ", ".join(
        f"{m} {w / 60:.1f} min" if isinstance(w, int | float) else f"{m} unknown"
        for m, w in table["wall_seconds"].items()
    )
    lines += ["", f"Wall time of each whole run (all agents in one program): {walls}.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = Parser(
        prog="python -m jaxloc.learner_comparison", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--runs", type=Path, default=Path("results"), help="default results")
    parser.add_argument("--quick", action="store_true", help="compare the --quick runs")
    parser.add_argument("--out", type=Path, help="default RUNS/grid_world_learners[/quick]")
    parser.add_argument("--force", action="store_true", help="replace earlier results")
    started = time.perf_counter()
    try:
        args = parser.parse_args(argv)
        out = args.out or args.runs / "grid_world_learners" / ("quick" if args.quick else "")
        out = out.resolve()
        check_out_folder(out)
        if (out / "comparison.json").exists() and not args.force:
            raise UsageError(f"{out} already holds results; use --force to replace them")
        found = find_runs(args.runs, args.quick)
        table = compare(found)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    results.atomic_write_json(out / "comparison.json", table)
    results.atomic_write_bytes(out / "comparison.md", markdown(table).encode())
    from jaxloc.plots.common import save_figures
    from jaxloc.plots.learners import comparison_figure

    series = {LEARNERS[n]: curves(n, f) for n, f in found.items()}
    save_figures(
        {"comparison.png": comparison_figure(series, control_finals(Path(table["source"])))},
        out / "figures",
    )
    command = "python -m jaxloc.learner_comparison " + shlex.join(
        argv if argv is not None else sys.argv[1:]
    )
    results.atomic_write_json(
        out / "provenance.json",
        results.provenance(command, time.perf_counter() - started, runs=table["runs"]),
    )
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
