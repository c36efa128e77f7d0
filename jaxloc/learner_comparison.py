"""Q-learning, PPO, DQN, imitation and the network's own control on the same networks
(beyond the thesis), for the grid world or the sonar robot.

`python -m jaxloc.learner_comparison [grid_world|sonar] [--runs results] [--source DIR]
[--quick] [--out DIR] [--force]` reads the finished learner runs of that world in
`RUNS/NAME` (`grid_world_rl`, `grid_world_ppo`, `grid_world_dqn`, `grid_world_imitation`,
or `sonar_rl`, `sonar_ppo`, `sonar_dqn`; `RUNS/NAME/quick` with `--quick`; a missing one
is left out, at least one is needed). All must have learned from the same run, and `DIR` (default
`RUNS/grid_world` or `RUNS/sonar`, with `/quick`) must be that run: its references come
from there. It writes to `--out` (default `RUNS/WORLD_learners`, with `/quick`):

* `comparison.md`, `comparison.json`: per configuration, mean ± std over seeds of each
  learner's final greedy values and of the references, the environment steps each agent
  trained on, and each run's wall time;
* `figures/comparison.png`: the headline value against environment steps;
* `provenance.json`.

Grid world: the values are completion and distance, the reference predictive control at
the source run's last evaluation. A learner's final values are those of its last
evaluation: 100 greedy attempts for PPO and DQN, the last epoch of 100 (greedy) episodes
for Q-learning.

Sonar robot: the values are the fractions of the source run's perturbed starts from which
a greedy drive makes the first corner and arrives, the references open-loop replay and
predictive control from the same starts. Q-learning is evaluated once, after training
(`greedy.json`); PPO and DQN at every evaluation.

Q-learning's environment steps are the sum of its episodes' lengths.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxloc.runtime import results
from jaxloc.runtime.cli import Parser, UsageError, check_analysis_folder

CONTROL = "predictive control"
REPLAY = "replay"


@dataclass(frozen=True)
class World:
    """What the comparison reads and reports for one world."""

    label: str  # for messages and titles
    learners: dict[str, str]  # sweep name -> method
    configuration: tuple[str, ...]  # the configuration fields that name a network
    columns: tuple[str, ...]  # those the tables show
    metrics: tuple[tuple[str, str], ...]  # (metric, table title)
    headline: str  # the metric of the figure
    curves: Callable[[str, Path, tuple], dict]
    references: Callable[[Path, tuple], dict]


def _runs_of(folder: Path, configuration: tuple) -> tuple[dict, list, np.ndarray, list]:
    """A run's arrays, a network key per row, its metrics and metric names."""
    arrays = results.load_metrics(folder)
    confs = results.configurations_of(arrays)
    keys = [
        (*(int(confs[cid][f]) for f in configuration), int(seed))
        for cid, seed in zip(arrays["config_id"], arrays["seed"])
    ]
    return (
        arrays,
        keys,
        arrays["metrics"].astype(np.float64),
        [str(n) for n in arrays["metric_names"]],
    )


def _q_learning_steps(arrays: dict, metrics: np.ndarray, names: list) -> np.ndarray:
    """Environment steps so far at each epoch: episodes per epoch x mean length, summed."""
    epoch = np.diff(arrays["passes"], prepend=0)
    return np.cumsum(metrics[:, :, names.index("steps")] * epoch, axis=1)


def grid_curves(name: str, folder: Path, configuration: tuple) -> dict:
    """`{(hidden, train_logs, horizon, seed): {"steps", "completion", "distance"}}`, each
    `[n_evals]`, of one learner run."""
    arrays, keys, metrics, names = _runs_of(folder, configuration)
    if name == "grid_world_rl":
        steps = _q_learning_steps(arrays, metrics, names)
    elif "env_steps" in names:
        steps = metrics[:, :, names.index("env_steps")]
    else:  # imitation takes no environment step
        steps = np.zeros(metrics.shape[:2])
    return {
        key: {
            "steps": steps[i],
            "completion": metrics[i, :, names.index("completion")],
            "distance": metrics[i, :, names.index("distance")],
        }
        for i, key in enumerate(keys)
    }


def grid_references(folder: Path, configuration: tuple) -> dict:
    """`{key: {"predictive control": {"completion", "distance"}}}` at the last evaluation
    of the grid-world run in `folder`."""
    _, keys, metrics, names = _runs_of(folder, configuration)
    return {
        key: {
            CONTROL: {
                "completion": float(metrics[i, -1, names.index("control_completion")]),
                "distance": float(metrics[i, -1, names.index("control_distance")]),
            }
        }
        for i, key in enumerate(keys)
    }


def sonar_curves(name: str, folder: Path, configuration: tuple) -> dict:
    """`{(hidden, horizon, seed): {"steps", "first_corner", "arrived"}}`, each `[n_evals]`
    (one evaluation, after training, for Q-learning)."""
    arrays, keys, metrics, names = _runs_of(folder, configuration)
    if name != "sonar_rl":
        return {
            key: {
                "steps": metrics[i, :, names.index("env_steps")],
                "first_corner": metrics[i, :, names.index("first_corner")],
                "arrived": metrics[i, :, names.index("completion")],
            }
            for i, key in enumerate(keys)
        }
    try:
        greedy = json.loads((folder / "greedy.json").read_text())
        starts, per_agent = greedy["starts"], {a["seed"]: a for a in greedy["per_agent"]}
    except (OSError, KeyError, ValueError) as err:
        raise UsageError(f"{folder}/greedy.json is missing or unreadable ({err})") from None
    steps = _q_learning_steps(arrays, metrics, names)
    return {
        key: {
            "steps": steps[i, -1:],
            "first_corner": np.array([1 - per_agent[key[-1]]["first_corner_missed"] / starts]),
            "arrived": np.array([per_agent[key[-1]]["arrivals"] / starts]),
        }
        for i, key in enumerate(keys)
    }


def sonar_references(folder: Path, configuration: tuple) -> dict:
    """`{key: {"replay" | "predictive control": {"first_corner", "arrived"}}}` from the
    sonar run's `control.json` (its control network, every seed)."""
    try:
        control = json.loads((folder / "control.json").read_text())
        starts, network = control["starts"], control["network"]
        per_seed = control["per_seed"]
    except (OSError, KeyError, ValueError) as err:
        raise UsageError(f"{folder}/control.json is missing or unreadable ({err})") from None
    conf = tuple(int(network[f]) for f in configuration)
    return {
        (*conf, int(s["seed"])): {
            method: {
                "first_corner": 1 - s[f"{prefix}_first_corner_missed"] / starts,
                "arrived": s[f"{prefix}_arrivals"] / starts,
            }
            for method, prefix in ((REPLAY, "replay"), (CONTROL, "predictive"))
        }
        for s in per_seed
    }


WORLDS = {
    "grid_world": World(
        label="grid-world",
        learners={
            "grid_world_rl": "Q-learning",
            "grid_world_ppo": "PPO",
            "grid_world_dqn": "DQN",
            "grid_world_imitation": "imitation",
        },
        configuration=("hidden", "train_logs", "horizon"),
        columns=("hidden", "train_logs"),  # every learner network has horizon 10
        metrics=(
            ("completion", "Completion (% of greedy attempts)"),
            ("distance", "Distance along the path (cells)"),
        ),
        headline="completion",
        curves=grid_curves,
        references=grid_references,
    ),
    "sonar": World(
        label="sonar",
        learners={"sonar_rl": "Q-learning", "sonar_ppo": "PPO", "sonar_dqn": "DQN"},
        configuration=("hidden", "horizon"),
        columns=("hidden", "horizon"),
        metrics=(
            ("first_corner", "First corner made (% of the perturbed starts)"),
            ("arrived", "Arrived (% of the perturbed starts)"),
        ),
        headline="first_corner",
        curves=sonar_curves,
        references=sonar_references,
    ),
}
PERCENT = {"completion", "first_corner", "arrived"}  # fractions, shown as %


def find_runs(world: World, runs: Path, quick: bool) -> tuple[dict[str, Path], dict]:
    """The finished learner runs under `runs`, checked to share their source run, and the
    source run's record as they name it."""
    found = {}
    for name in world.learners:
        folder = runs / name / "quick" if quick else runs / name
        if (folder / "metrics.npz").is_file():
            found[name] = folder
    if not found:
        wanted = ", ".join(str(runs / n / ("quick" if quick else "")) for n in world.learners)
        raise UsageError(f"no finished learner run in {wanted}")
    sources = {}
    for name, folder in found.items():
        source = results.read_provenance(folder).get("source")
        if not isinstance(source, dict) or "finished" not in source:
            raise UsageError(f"{folder}/provenance.json names no source run")
        sources[name] = source
    # A run is known by when it finished (and its commit): its folder differs by clone.
    identity = {n: (s["finished"], s.get("git_commit")) for n, s in sources.items()}
    if len(set(identity.values())) > 1:
        listed = "; ".join(f"{n}: {s.get('folder')} ({s['finished']})" for n, s in sources.items())
        raise UsageError(f"the runs learned from different {world.label} runs: {listed}")
    return found, next(iter(sources.values()))


def check_source(folder: Path, named: dict) -> None:
    """`folder` must be the run the learners name (same finish time and commit)."""
    record = results.read_provenance(folder)
    same = record.get("finished") == named["finished"] and (
        named.get("git_commit") is None or record.get("git_commit") == named["git_commit"]
    )
    if not same:
        raise UsageError(
            f"{folder} is not the run the learners learned from (it finished at "
            f"{record.get('finished', 'an unknown time')}, theirs at {named['finished']}); "
            "name that run with --source"
        )


def read_runs(world: World, found: dict[str, Path], source: Path) -> tuple[dict, dict]:
    """Each learner's curves, by method, and the references of the source run."""
    series = {world.learners[n]: world.curves(n, f, world.configuration) for n, f in found.items()}
    return series, world.references(source, world.configuration)


def compare(world: World, found: dict[str, Path], source: Path, series, references) -> dict:
    """The comparison table (JSON-ready): per configuration, each method's final values."""
    keys = sorted(set.intersection(*(set(c) for c in series.values())))
    rows = []
    for conf in sorted({k[:-1] for k in keys}):
        seeds = [k for k in keys if k[:-1] == conf]
        row = {**dict(zip(world.configuration, conf)), "seeds": len(seeds)}
        methods = {}
        if all(k in references for k in seeds):
            for method in references[seeds[0]]:
                methods[method] = {
                    m: _mean_std([references[k][method][m] for k in seeds])
                    for m, _ in world.metrics
                    if m in references[seeds[0]][method]
                }
        for method, table in series.items():
            methods[method] = {
                **{m: _mean_std([table[k][m][-1] for k in seeds]) for m, _ in world.metrics},
                "env_steps": _mean_std([table[k]["steps"][-1] for k in seeds]),
            }
        rows.append({**row, "methods": methods})
    walls = {
        world.learners[n]: results.read_provenance(f).get("wall_seconds") for n, f in found.items()
    }
    return {
        "source": str(source),
        "runs": {world.learners[n]: str(f) for n, f in found.items()},
        "wall_seconds": walls,
        "configurations": rows,
    }


def _mean_std(values) -> list[float]:
    values = np.asarray(values, np.float64)
    return [float(values.mean()), float(values.std())]


FIELD_TITLES = {"hidden": "hidden", "train_logs": "logs", "horizon": "horizon"}


def markdown(world: World, table: dict) -> str:
    methods = [m for r in table["configurations"] for m in r["methods"]]
    present = list(dict.fromkeys(methods))
    shown = world.columns

    def cell(row, method, metric, scale=1.0, digits=1):
        value = row["methods"].get(method, {}).get(metric)
        if value is None:
            return "–"
        return f"{scale * value[0]:.{digits}f} ± {scale * value[1]:.{digits}f}"

    def conf_cells(r):
        return " | ".join(str(r[f]) for f in shown)

    head = " | ".join(FIELD_TITLES[f] for f in shown)
    lines = [
        "# Learners and the network's own control, on the same networks\n",
        f"Networks of `{table['source']}`; runs: "
        + ", ".join(f"{m} `{f}`" for m, f in table["runs"].items())
        + ". Final greedy values, mean ± std over seeds.\n",
    ]
    for metric, title in world.metrics:
        scale = 100.0 if metric in PERCENT else 1.0
        lines += [f"## {title}\n", f"| {head} | seeds | " + " | ".join(present) + " |"]
        lines.append("|" + "---|" * (len(shown) + 1 + len(present)))
        for r in table["configurations"]:
            cells = [cell(r, m, metric, scale) for m in present]
            lines.append(f"| {conf_cells(r)} | {r['seeds']} | " + " | ".join(cells) + " |")
        lines.append("")
    learners = list(table["runs"])
    lines += ["## Cost\n", f"| {head} | " + " | ".join(f"{m} env steps" for m in learners) + " |"]
    lines.append("|" + "---|" * (len(shown) + len(learners)))
    for r in table["configurations"]:
        cells = [cell(r, m, "env_steps", 1e-6, 2) + " M" for m in learners]
        lines.append(f"| {conf_cells(r)} | " + " | ".join(cells) + " |")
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
    parser.add_argument("world", nargs="?", default="grid_world", choices=sorted(WORLDS))
    parser.add_argument("--runs", type=Path, default=Path("results"), help="default results")
    parser.add_argument("--source", type=Path, help="the run they learned from: RUNS/WORLD")
    parser.add_argument("--quick", action="store_true", help="compare the --quick runs")
    parser.add_argument("--out", type=Path, help="default RUNS/WORLD_learners[/quick]")
    parser.add_argument("--force", action="store_true", help="replace earlier results")
    started = time.perf_counter()
    try:
        args = parser.parse_args(argv)
        world = WORLDS[args.world]
        sub = "quick" if args.quick else ""
        out = (args.out or args.runs / f"{args.world}_learners" / sub).resolve()
        check_analysis_folder(out, "comparison.json", args.force)
        found, named = find_runs(world, args.runs, args.quick)
        source = args.source or args.runs / args.world / sub
        check_source(source, named)
        series, references = read_runs(world, found, source)
        table = compare(world, found, source, series, references)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    results.atomic_write_json(out / "comparison.json", table)
    results.atomic_write_bytes(out / "comparison.md", markdown(world, table).encode())
    from jaxloc.plots.common import save_figures
    from jaxloc.plots.learners import comparison_figure, sonar_comparison_figure

    draw = comparison_figure if args.world == "grid_world" else sonar_comparison_figure
    save_figures({"comparison.png": draw(series, references)}, out / "figures")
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
