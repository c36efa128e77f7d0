"""Paired ablations: `python -m jaxloc.ablation NAME [--quick] [--only A,B] [--resume] ...`.

An ablation file (`sweeps/NAME.toml`) names a sweep (`sweep`), the sweep file its variants
start from (`base`, beside it), overrides that every variant shares (`[common]`), one table
per variant (`[variants.VARIANT]`, with the sections of a sweep file) and a `[quick]` table
applied to every variant with `--quick`. The first variant is the reference.

Each variant runs as a sweep of its own in `OUT/VARIANT/`, with its whole sweep file
written beside it (`sweep.toml`): `python -m jaxloc.sweep SWEEP --config
OUT/VARIANT/sweep.toml --out OUT/VARIANT` makes the same run, and an interrupted variant
resumes like any sweep. All variants run the same configurations on the same seeds, so
their worlds, logs, initial weights and evaluation noise are the same wherever a variant
does not change them, and the summary compares each variant seed by seed with the
reference: `OUT/summary.json`, `OUT/summary.md` and `OUT/figures/`; where the sweep
measures more after training (its `outcomes`), those too.

A sweep over another run's networks (`[source]`) pairs its variants through that run: they
may read different runs when these share their seeds and configurations, such as two
variants of one ablation. `[quick.variants.VARIANT]` then gives each its `--quick` source.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import shlex
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from jaxloc.runtime.cli import SWEEPS, Parser, UsageError, check_out_folder, use_every_core

if __name__ == "__main__":  # `python -m jaxloc.ablation`: before the imports below start JAX
    use_every_core()

from jaxloc.experiments import EXPERIMENTS  # noqa: E402
from jaxloc.runtime import config as config_lib  # noqa: E402
from jaxloc.runtime import results  # noqa: E402
from jaxloc.runtime.config import ConfigError, require  # noqa: E402
from jaxloc.runtime.runs import shown  # noqa: E402

UNITS = {"pass": "passes"}  # the column naming what a run counts
KEYS = ("sweep", "base", "compare", "final_points", "common", "variants", "quick")


@dataclasses.dataclass(frozen=True)
class Ablation:
    sweep: str  # the sweep every variant runs
    variants: dict  # name -> (full sweep-file table, config)
    compare: tuple[str, ...]  # the metrics the summary compares (default: all of the sweep's)
    final_points: int = 1  # the summary averages each run's last `final_points` evaluations
    outcomes: object = None  # the sweep's `outcomes(folder)`, where it has one


def source_pairing(source) -> tuple | None:
    """What a source run shares with the runs its networks are paired with: its seeds,
    root seed and configurations, and the rest of `[source]` (the networks chosen)."""
    if source is None:
        return None
    saved = json.loads((results.source_folder(source.results) / "config.json").read_text())
    sweep = saved.get("sweep", {})
    return (
        dataclasses.replace(source, results=""),
        sweep.get("seeds"),
        sweep.get("root_seed"),
        json.dumps(saved.get("grid"), sort_keys=True),
    )


def pairing(experiment, cfg) -> tuple:
    """What every variant must share to be compared seed by seed: the seeds and
    configurations, or for a sweep that reads another run's networks, those of that run."""
    sweep = getattr(cfg, "sweep", None)
    schedule = getattr(cfg, "schedule", None)
    return (
        getattr(sweep, "seeds", None),
        getattr(sweep, "root_seed", None),
        getattr(schedule, "root_seed", None),
        source_pairing(getattr(cfg, "source", None)),
        experiment.configurations(cfg) if experiment.configurations is not None else None,
    )


def load(path: Path, quick: bool = False) -> Ablation:
    """Read and check an ablation file; every variant's configuration is checked like a
    sweep file, and all must share their configurations and seeds."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"ablation file {path} does not exist")
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path} is not valid TOML: {err}") from None
    unknown = sorted(set(table) - set(KEYS))
    require(not unknown, f"{path}: unknown key {unknown[:1]} (known: {', '.join(KEYS)})")
    sweep = table.get("sweep")
    require(sweep in EXPERIMENTS, f"{path}: sweep must be one of {', '.join(EXPERIMENTS)}")
    require(isinstance(table.get("base"), str), f"{path}: base must name a sweep file")
    base_path = path.parent / table["base"]
    require(base_path.is_file(), f"{path}: base sweep file {base_path} does not exist")
    base = tomllib.loads(base_path.read_text(encoding="utf-8"))
    base.pop("quick", None)
    variants = table.get("variants")
    require(
        isinstance(variants, dict)
        and variants
        and all(isinstance(v, dict) for v in variants.values()),
        f"{path}: [variants] must hold one table per variant",
    )
    for name in ("common", "quick"):
        require(isinstance(table.get(name, {}), dict), f"{path}: [{name}] must be a table")
    quick_all = dict(table.get("quick", {}))
    quick_each = quick_all.pop("variants", {})
    unknown = sorted(set(quick_each) - set(variants))
    require(not unknown, f"{path}: [quick.variants] names no variant: {unknown[:1]}")
    experiment = EXPERIMENTS[sweep]
    loaded = {}
    for name, overrides in variants.items():
        require(
            name.replace("_", "").isalnum(), f"{path}: variant name {name!r} is not a plain word"
        )
        merged = config_lib.merge(config_lib.merge(base, table.get("common", {})), overrides)
        if quick:
            merged = config_lib.merge(config_lib.merge(merged, quick_all), quick_each.get(name, {}))
        try:
            cfg = config_lib.from_dict(experiment.Config, merged)
            experiment.validate(cfg)
        except ConfigError as err:
            raise ConfigError(f"{path}, variant {name}: {err}") from None
        loaded[name] = (merged, cfg)
    first_name, (_, first) = next(iter(loaded.items()))
    for name, (_, cfg) in loaded.items():
        require(
            pairing(experiment, cfg) == pairing(experiment, first),
            f"{path}: variant {name} changes the seeds, the configurations or the networks "
            f"it reads; variants are compared seed by seed with {first_name} and must share them",
        )
    compare = tuple(table.get("compare", experiment.METRICS))
    unknown = sorted(set(compare) - set(experiment.METRICS))
    require(not unknown, f"{path}: compare names no metric of {sweep}: {unknown[:1]}")
    final_points = table.get("final_points", 1)
    require(
        type(final_points) is int and final_points > 0,
        f"{path}: final_points must be an integer > 0",
    )
    return Ablation(
        sweep=sweep,
        variants=loaded,
        compare=compare,
        final_points=final_points,
        outcomes=getattr(experiment, "outcomes", None),
    )


def variant_state(folder: Path, cfg) -> str:
    """'new', 'finished', 'unfinished' (checkpointed) or 'started' (stopped before its
    first checkpoint): what `folder` holds of the variant `cfg`; a `UsageError` when it
    holds another run."""
    if not (folder / "config.json").is_file():
        return "new"
    try:
        saved = json.loads((folder / "config.json").read_text())
    except (ValueError, UnicodeDecodeError):
        saved = None
    if not config_lib.matches(saved, cfg):
        raise UsageError(f"{folder} holds a run of another configuration")
    if (folder / "metrics.npz").is_file():
        return "finished"
    checkpoints = folder / "checkpoints"
    return "unfinished" if checkpoints.is_dir() and any(checkpoints.iterdir()) else "started"


def paired_stats(values: np.ndarray, reference: np.ndarray) -> dict:
    """Mean and sd over seeds of `values [seeds]`, and its difference from `reference`
    seed by seed: mean, sem and on how many seeds it is higher / lower."""
    values = np.asarray(values, np.float64)
    diff = values - np.asarray(reference, np.float64)
    return {
        "mean": float(values.mean()),
        "std": float(values.std()),
        "diff_mean": float(diff.mean()),
        "diff_sem": float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else 0.0,
        "higher": int((diff > 0).sum()),
        "lower": int((diff < 0).sum()),
    }


def paired_summary(folders: dict[str, Path], compare, final_points: int = 1, outcomes=None):
    """Per configuration and variant, each metric of `compare` at the end of the run (the
    mean of its last `final_points` evaluations) over seeds, and its difference from the
    reference variant (the first), seed by seed; with the sweep's `outcomes`, those of the
    configuration they measure under `"outcomes"` alike."""
    arrays = {name: results.load_metrics(folder) for name, folder in folders.items()}
    measured = {name: outcomes(folder) for name, folder in folders.items()} if outcomes else {}
    reference = next(iter(arrays.values()))
    confs = results.configurations_of(reference)
    summary = []
    for cid, labels in enumerate(confs):
        rows = {}
        base_final = None
        for name, a in arrays.items():
            order = np.argsort(a["seed"][a["config_id"] == cid])
            names = [str(n) for n in a["metric_names"]]
            final = a["metrics"][a["config_id"] == cid][order, -final_points:, :].mean(axis=1)
            values = {m: final[:, names.index(m)] for m in compare}
            base_final = values if base_final is None else base_final
            stats = {"passes": int(a["passes"][-1]), "seeds": len(order)}
            stats.update({m: paired_stats(v, base_final[m]) for m, v in values.items()})
            rows[name] = stats
        entry = {"configuration": labels, "variants": rows}
        if measured and all(conf == labels for conf, _ in measured.values()):
            base = next(iter(measured.values()))[1]
            entry["outcomes"] = {
                name: {k: paired_stats(v, base[k]) for k, v in values.items()}
                for name, (_, values) in measured.items()
            }
        summary.append(entry)
    return {
        "reference": next(iter(arrays)),
        "final_points": final_points,
        "unit": str(reference["unit"]),
        "compare": list(compare),
        "configurations": summary,
    }


def _cells(stats: dict, names) -> str:
    return " | ".join(
        f"{stats[m]['mean']:.4g} ± {stats[m]['std']:.2g} | {stats[m]['diff_mean']:+.3g} ± "
        f"{stats[m]['diff_sem']:.2g} | {stats[m]['higher']}/{stats[m]['lower']}"
        for m in names
    )


def summary_markdown(summary: dict) -> str:
    points = summary["final_points"]
    when = "final values" if points == 1 else f"means over the last {points} evaluations"
    lines = [
        f"Per variant: {when}, mean ± sd over seeds; Δ: the paired difference from "
        f"`{summary['reference']}` (mean ± sem over seeds), and on how many seeds the variant "
        "is higher / lower.",
        "",
    ]
    for entry in summary["configurations"]:
        labels = ", ".join(f"{k} {v}" for k, v in entry["configuration"].items())
        metrics = summary["compare"]
        header = " | ".join(f"{m} | Δ {m} | higher/lower" for m in metrics)
        lines += [
            f"## {labels}",
            "",
            f"| variant | {UNITS.get(summary['unit'], summary['unit'] + 's')} | {header} |",
            "|---|---|" + "---|---|---|" * len(metrics),
        ]
        for name, s in entry["variants"].items():
            lines.append(f"| {name} | {s['passes']} | {_cells(s, metrics)} |")
        lines.append("")
        # What was measured after training: one row per quantity, one column group per variant.
        if "outcomes" in entry:
            variants = list(entry["outcomes"])
            header = " | ".join(f"{v} | Δ | higher/lower" for v in variants)
            lines += [
                "After training:",
                "",
                f"| quantity | {header} |",
                "|---|" + "---|---|---|" * len(variants),
            ]
            for k in entry["outcomes"][variants[0]]:
                cells = " | ".join(_cells({v: entry["outcomes"][v][k]}, [v]) for v in variants)
                lines.append(f"| {k} | {cells} |")
            lines.append("")
    return "\n".join(lines)


def parse_args(argv):
    parser = Parser(
        prog="python -m jaxloc.ablation",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("name", help="ablation file sweeps/NAME.toml (e.g. fidelity)")
    parser.add_argument("--config", type=Path, help="ablation file (default sweeps/NAME.toml)")
    parser.add_argument("--quick", action="store_true", help="apply the file's [quick] table")
    parser.add_argument(
        "--out", type=Path, help="results folder (default results/NAME, results/NAME/quick)"
    )
    parser.add_argument("--only", help="comma-separated variants to run (default: all)")
    parser.add_argument(
        "--resume", action="store_true", help="continue unfinished variants, keep finished ones"
    )
    parser.add_argument("--force", action="store_true", help="replace the variants' results")
    parser.add_argument("--strategy", default="auto", help="batch strategy (see jaxloc.sweep)")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    return parser.parse_args(argv)


def resolve(args):
    """Everything checked before anything is written: `(ablation, out, chosen, states)`."""
    if args.resume and args.force:
        raise UsageError("--resume and --force exclude each other")
    path = args.config or SWEEPS / f"{args.name}.toml"
    ablation = load(path, quick=args.quick)
    out = (args.out or results.default_folder(path, args.quick)).resolve()
    check_out_folder(out)
    chosen = list(ablation.variants)
    if args.only:
        chosen = [v.strip() for v in args.only.split(",")]
        unknown = [v for v in chosen if v not in ablation.variants]
        if unknown:
            raise UsageError(
                f"--only: unknown variant {unknown[0]!r} (known: {', '.join(ablation.variants)})"
            )
    states = {name: variant_state(out / name, ablation.variants[name][1]) for name in chosen}
    held = [name for name, state in states.items() if state != "new"]
    if held and not (args.resume or args.force):
        raise UsageError(
            f"{out} already holds variants ({', '.join(held)}); use --resume to continue "
            "or --force to replace them"
        )
    return ablation, out, chosen, states


def run(args, argv: list[str]) -> Path:
    ablation, out, chosen, states = resolve(args)
    results.imported_commit()  # read now: the variants may run for hours
    from jaxloc import sweep

    started = time.perf_counter()
    for name in chosen:
        if states[name] == "finished" and not args.force:
            print(f"{name}: finished, kept", file=sys.stderr)
            continue
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        sweep_file = folder / "sweep.toml"
        results.atomic_write_bytes(
            sweep_file, config_lib.to_toml(ablation.variants[name][0]).encode()
        )
        words = [ablation.sweep, "--config", shown(sweep_file), "--out", shown(folder)]
        words += ["--strategy", args.strategy] if args.strategy != "auto" else []
        words += ["--no-figures"] if args.no_figures else []
        if args.force and states[name] != "new":
            words.append("--force")
        elif states[name] == "unfinished":
            words.append("--resume")
        elif states[name] == "started":  # nothing to resume: start that variant again
            words.append("--force")
        print(f"{name}: python -m jaxloc.sweep {shlex.join(words)}", file=sys.stderr)
        try:
            sweep.run(sweep.parse_args(words), words)
        except sweep.Interrupted:
            again = [a for a in argv if a != "--force"] + (
                [] if "--resume" in argv else ["--resume"]
            )
            raise sweep.Interrupted(
                f"interrupted in variant {name}: continue with python -m jaxloc.ablation "
                f"{shlex.join(again)}"
            ) from None
    finished = {
        name: out / name
        for name in ablation.variants
        if (out / name / "metrics.npz").is_file()
        and variant_state(out / name, ablation.variants[name][1]) == "finished"
    }
    summary = paired_summary(finished, ablation.compare, ablation.final_points, ablation.outcomes)
    summary["provenance"] = {
        "command": "python -m jaxloc.ablation " + shlex.join(argv),
        "git_commit": results.imported_commit(),
        "machine": {"cpu": results.cpu_model(), "node": platform.node()},
        "wall_seconds": round(time.perf_counter() - started, 1),
        "variants": {name: str(folder.relative_to(out)) for name, folder in finished.items()},
    }
    results.atomic_write_json(out / "summary.json", summary)
    results.atomic_write_bytes(out / "summary.md", summary_markdown(summary).encode())
    if not args.no_figures:
        from jaxloc.plots.ablation import plot_ablation

        plot_ablation(out, finished, ablation.compare)
    return out


def main(argv=None) -> int:
    use_every_core()  # where JAX has not started yet (see `cli.use_every_core`)
    from jaxloc import sweep

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        out = run(parse_args(argv), argv)
    except (ConfigError, UsageError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, sweep.Interrupted) as err:
        print(str(err) or "interrupted", file=sys.stderr)
        return 130
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
