"""The whole grid-world sweep (reduced seeds and passes) run three ways: throughput in
experiment-passes per second (training and evaluation), and compile time.

    python benchmarks/sweep.py                 # full run -> results/benchmarks/sweep.*
    python benchmarks/sweep.py --smoke         # seconds, into a temporary folder
    python benchmarks/sweep.py --fused-only --eval-every 200   # the fused program alone

Variants, all on the same plan (sweeps/grid_world.toml with `--seeds`, `--passes`,
`--eval-every`, `--chunk-passes` replaced) and all devices (2 CPU devices on the CPU):

* `fused`: one `Program` over all shape groups (six) with `auto_strategies`, as
  `python -m jaxloc.sweep` builds it;
* `per_configuration`: one program per configuration (18), run one after another,
  each over that configuration's seeds only, strategies again from `auto_strategies`;
* `padded_vmap` / `padded_auto`: every experiment padded to the largest shape (the most
  hidden units, the longest horizon) in one group, batched with `vmap` or with the
  strategy `auto_strategies` picks for it. Padded hidden units and predictions are
  switched off in training (`elman`'s masked pass, kept private for this benchmark), so
  the padded program computes what the fused one does (checked: max differences are
  reported).

Each variant runs the plan's chunks from Python as `jaxloc.sweep` does, minus the
checkpoints and NaN checks. `setup` = building the program and its initial states
(including compiling `init`), `compile` = compiling the chunk program ahead of time,
`run` = every chunk from fresh initial states, the best of `--repeats` runs; throughput =
experiments x passes / run seconds. Every variant is compiled before any runs, then the
variants take turns, one run each per round, so that a slow spell of the machine touches
them all; the fused / best-alternative ratio is also given per round. Repeats must
compute the same metrics bit for bit (checked).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import common  # before jax: it forces the CPU device count

common.force_cpu_devices(2)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxloc.algorithms import metrics  # noqa: E402
from jaxloc.envs import grid_world as env  # noqa: E402
from jaxloc.experiments import common as exp_common  # noqa: E402
from jaxloc.experiments import grid_world  # noqa: E402
from jaxloc.models import elman  # noqa: E402
from jaxloc.runtime import config as config_lib  # noqa: E402
from jaxloc.runtime.plan import Group, Plan  # noqa: E402
from jaxloc.runtime.program import Program, auto_strategies  # noqa: E402
from jaxloc.tasks import grid_path  # noqa: E402

SWEEP_FILE = common.REPO / "sweeps" / "grid_world.toml"
ERROR_METRICS = ("train", "test", "overlapping", "different", "train_loss")
CONTROL_METRICS = ("control_distance", "control_completion")
DEFAULTS = {
    "seeds": 4,
    "passes": 400,
    "eval_every": 100,
    "chunk_passes": 200,
    "repeats": 3,
    "padded_strategies": ["vmap", "auto"],
}
SMOKE = {
    "seeds": 2,
    "passes": 20,
    "eval_every": 10,
    "chunk_passes": 10,
    "repeats": 1,
    "padded_strategies": ["vmap"],
}


# --------------------------------------------------------------------------------------
# The padded experiment: every configuration at the largest shape, in one group
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PaddedSpec:
    """One group at the padded shape `base.hidden x base.horizon`; `shapes[row["shape"]]`
    is the true `(hidden, horizon)` of an experiment."""

    base: grid_world.GroupSpec
    shapes: tuple[tuple[int, int], ...]


class PaddedGridWorld:
    """`grid_world` with every model zero-padded to one shape: same keys, same data, same
    training and evaluation, extra units switched off by `elman`'s masked training."""

    @staticmethod
    def init(spec: PaddedSpec, row, data):
        """The true-shape `grid_world.init` parameters, zero-padded (`lax.switch` on shape)."""
        del data
        base = spec.base
        key = exp_common.experiment_key(base.root_seed, row["config_id"], row["seed"])

        def branch(hidden: int, horizon: int):
            return lambda k: elman.zero_padded(
                elman.init_params(k, env.N_IN, hidden, horizon), base.hidden, base.horizon
            )

        params = jax.lax.switch(
            row["shape"], [branch(h, n) for h, n in spec.shapes], jax.random.fold_in(key, 0)
        )
        return {"params": params, "velocity": elman.zeros_like(params), "passes": jnp.int32(0)}

    @staticmethod
    def block(spec: PaddedSpec, state, row, data, eval_index):
        """`grid_world.block` with `active_hidden` / `active_horizon` = the true shape."""
        base = spec.base
        seed_data = grid_world.seed_data_of(row, data)
        n_logs, hidden, horizon = row["train_logs"], row["hidden"], row["horizon"]

        params, velocity, losses = elman.masked_train_passes(
            state["params"],
            state["velocity"],
            seed_data["train_x"],
            seed_data["train_len"],
            base.eval_every,
            first_pass=state["passes"],
            n_logs=n_logs,
            lr=row["lr"],
            momentum=row["momentum"],
            active_hidden=hidden,
            active_horizon=horizon,
            steps=grid_world.longest_log(data) - 1,
        )
        passes = state["passes"] + base.eval_every

        def one_log(x_log, n):
            # Padded hidden units have zero outgoing weights: the unmasked forward predicts
            # exactly what the true-shape model does.
            preds, _ = elman.predict_log(params, x_log, n)
            errors = metrics.offline_prediction_error(preds, x_log, n, horizon=horizon)
            return metrics.masked_mean(errors, n)

        def error(name: str, count=None):
            return grid_world.mean_over_logs(
                one_log, seed_data[f"{name}_x"], seed_data[f"{name}_len"], count
            )

        errors = [error("train", n_logs)]
        errors += [error(name) for name in grid_world.EVAL_SETS]
        # The controller's unmasked forward is exact too.
        key = exp_common.experiment_key(base.root_seed, row["config_id"], row["seed"])
        path = env.make_paths(base.world)["original"]
        distance, completion = grid_path.control_scores(
            jax.random.fold_in(key, 1 + eval_index),
            params,
            seed_data["world"],
            path,
            base.world,
            base.eval.control_attempts,
            base.eval.control_lookahead,
            base.eval.control_max_steps,
        )
        values = jnp.stack(
            errors + [distance.astype(jnp.float32), completion.astype(jnp.float32), losses.mean()]
        )
        return {"params": params, "velocity": velocity, "passes": passes}, values


def padded_plan(plan: Plan) -> Plan:
    """All groups of `plan` as one group at the largest hidden size and horizon."""
    shapes = tuple((g.static.hidden, g.static.horizon) for g in plan.groups)
    base = dataclasses.replace(
        plan.groups[0].static, hidden=max(h for h, _ in shapes), horizon=max(n for _, n in shapes)
    )
    rows = {
        name: np.concatenate([g.rows[name] for g in plan.groups]) for name in plan.groups[0].rows
    }
    sizes = [g.size for g in plan.groups]
    for name, values in (
        ("shape", range(len(shapes))),
        ("hidden", [h for h, _ in shapes]),
        ("horizon", [n for _, n in shapes]),
    ):
        rows[name] = np.repeat(np.asarray(list(values), np.int32), sizes)
    group = Group(
        name=f"padded_n{base.horizon}_h{base.hidden}",
        static=PaddedSpec(base=base, shapes=shapes),
        rows=rows,
    )
    return dataclasses.replace(plan, groups=(group,))


def per_configuration_plans(plan: Plan) -> list[Plan]:
    """One plan per configuration id: its group's static, only its rows."""
    plans = []
    for config_id in range(len(plan.configurations)):
        for group in plan.groups:
            keep = group.rows["config_id"] == config_id
            if keep.any():
                rows = {name: column[keep] for name, column in group.rows.items()}
                one = Group(name=f"{group.name}_c{config_id}", static=group.static, rows=rows)
                plans.append(dataclasses.replace(plan, groups=(one,)))
    return plans


# --------------------------------------------------------------------------------------
# Running and timing
# --------------------------------------------------------------------------------------


@dataclasses.dataclass
class Variant:
    """One way to run the sweep: its programs (built and compiled), their plans, and the
    seconds of every timed run of all of them."""

    name: str
    plans: list[Plan]
    programs: list[Program]
    strategies: list[str]
    setup: float
    compile: float
    runs: list[float] = dataclasses.field(default_factory=list)
    metrics: np.ndarray | None = None


def prepare(name: str, experiment, plans: list[Plan], strategy: str, platform: str) -> Variant:
    """Build every program of a variant (`strategy` "auto" or a fixed one), make its
    initial states (compiling `init`) and compile its chunk program ahead of time."""
    setup = compile_seconds = 0.0
    programs, used = [], []
    for plan in plans:
        strategies = (
            auto_strategies(experiment, plan, platform)
            if strategy == "auto"
            else [strategy] * len(plan.groups)
        )
        start = time.perf_counter()
        program = Program(experiment, plan, strategies)
        states = jax.block_until_ready(program.init())
        setup += time.perf_counter() - start
        compile_seconds += program.compile(states)
        programs.append(program)
        used += [f"{g.name}:{s}" for g, s in zip(plan.groups, strategies, strict=True)]
    print(
        f"{name}: built and compiled (setup {setup:.1f} s, compile {compile_seconds:.1f} s)",
        flush=True,
    )
    return Variant(name, plans, programs, used, setup, compile_seconds)


def run_once(variant: Variant) -> None:
    """Every chunk of every program of `variant` from fresh initial states (made before
    the clock starts), as `jaxloc.sweep` runs them; appends the seconds, keeps the metrics
    in plan order and checks that a repeat computed the same ones bit for bit."""
    initial = jax.block_until_ready([program.init() for program in variant.programs])
    start = time.perf_counter()
    per_program = []
    for program, plan, states in zip(variant.programs, variant.plans, initial, strict=True):
        chunks = []
        for chunk in range(plan.passes // plan.chunk_passes):
            states, values = program.chunk(states, chunk * program.evals_per_chunk)
            chunks.append(np.concatenate(values))
        per_program.append(np.concatenate(chunks, axis=1))
    variant.runs.append(time.perf_counter() - start)
    print(f"{variant.name}: run {len(variant.runs)} took {variant.runs[-1]:.1f} s", flush=True)
    keys = np.concatenate(
        [
            np.stack([g.rows["config_id"], g.rows["seed"]], axis=1)
            for plan in variant.plans
            for g in plan.groups
        ]
    )
    metrics = np.concatenate(per_program)[np.lexsort((keys[:, 1], keys[:, 0]))]
    if variant.metrics is not None and not np.array_equal(metrics, variant.metrics, equal_nan=True):
        raise RuntimeError(f"{variant.name}: a repeat computed different metrics")
    variant.metrics = metrics


def summary(variant: Variant) -> dict:
    """The JSON entry of a variant: times (the run as its best repeat) and throughputs."""
    experiments = sum(g.size for plan in variant.plans for g in plan.groups)
    work = experiments * variant.plans[0].passes
    run = min(variant.runs)
    total = variant.setup + variant.compile + run
    return {
        "name": variant.name,
        "programs": len(variant.programs),
        "strategies": variant.strategies,
        "experiments": experiments,
        "setup_seconds": variant.setup,
        "compile_seconds": variant.compile,
        "run_seconds": run,
        "run_seconds_each_repeat": variant.runs,
        "total_seconds": total,
        "experiment_passes_per_second": work / run,
        "end_to_end_experiment_passes_per_second": work / total,
    }


def max_differences(variant: Variant, reference: Variant, metric_names) -> dict:
    """Largest |difference| from the reference's metrics, over error and control metrics."""
    diff = np.abs(variant.metrics - reference.metrics)
    pick = {"errors": ERROR_METRICS, "control": CONTROL_METRICS}
    return {
        label: float(diff[..., [metric_names.index(m) for m in names]].max())
        for label, names in pick.items()
    }


def make_config(args) -> grid_world.Config:
    """The paper sweep file with the benchmark's sweep section (and, smoke, a tiny grid)."""
    cfg = config_lib.load(SWEEP_FILE, grid_world.Config)
    sweep = dataclasses.replace(
        cfg.sweep,
        seeds=args.seeds,
        passes=args.passes,
        eval_every=args.eval_every,
        chunk_passes=args.chunk_passes,
    )
    cfg = dataclasses.replace(cfg, sweep=sweep)
    if args.smoke:
        # Two configurations: the padded variant pads the horizon (its hidden-unit
        # padding is tests/test_padding.py's).
        grid = grid_world.GridSection(horizons=(1, 3), hidden=(3,), train_logs=(2,))
        evals = dataclasses.replace(
            cfg.eval,
            test_logs=2,
            overlapping_logs=2,
            different_logs=2,
            control_attempts=4,
            control_max_steps=40,
        )
        cfg = dataclasses.replace(cfg, grid=grid, eval=evals)
    grid_world.validate(cfg)
    return cfg


def benchmark(args, cfg: grid_world.Config) -> dict:
    """The variants on one plan, each built and compiled first, then run `args.repeats`
    times taking turns (so that a slow spell of the machine touches every variant); the
    fused one is the reference for the differences."""
    plan = grid_world.make_plan(cfg)
    platform = jax.devices()[0].platform
    padded = padded_plan(plan)
    for strategy in [] if args.fused_only else args.padded_strategies:
        if strategy != "auto":
            common.refuse_unrunnable(padded, strategy, len(jax.devices()), "--padded-strategies")
    variants = [prepare("fused", grid_world, [plan], "auto", platform)]
    if not args.fused_only:
        variants.append(
            prepare(
                "per_configuration", grid_world, per_configuration_plans(plan), "auto", platform
            )
        )
        for strategy in args.padded_strategies:
            variants.append(
                prepare(f"padded_{strategy}", PaddedGridWorld, [padded], strategy, platform)
            )
    for _ in range(args.repeats):
        for variant in variants:
            run_once(variant)
    summaries = []
    for variant in variants:
        summaries.append(summary(variant))
        summaries[-1]["max_abs_difference_vs_fused"] = max_differences(
            variant, variants[0], plan.metric_names
        )
    ratio = fused_ratios(summaries[0], summaries[1:])
    if ratio is not None:
        print(
            f"fused / best alternative ({ratio['best_alternative']}): "
            f"{ratio['run_throughput']:.2f}x run throughput",
            flush=True,
        )
    return {
        "benchmark": "sweep",
        "method": __doc__.split("\n\n", 2)[2].strip(),
        "settings": {
            "smoke": args.smoke,
            "sweep_file": str(SWEEP_FILE.relative_to(common.REPO)),
            "configurations": len(plan.configurations),
            "groups": [g.name for g in plan.groups],
            "padded_shape": [
                padded.groups[0].static.base.hidden,
                padded.groups[0].static.base.horizon,
            ],
            **dataclasses.asdict(cfg.sweep),
            "experiments": sum(g.size for g in plan.groups),
            "repeats": args.repeats,
        },
        "variants": summaries,
        "fused_over_best_alternative": ratio,
    }


def fused_ratios(fused: dict, alternatives: list[dict]) -> dict | None:
    """Fused throughput over the best alternative's, run alone and end to end (None
    without alternatives)."""
    if not alternatives:
        return None
    best = max(alternatives, key=lambda v: v["experiment_passes_per_second"])
    best_e2e = max(alternatives, key=lambda v: v["end_to_end_experiment_passes_per_second"])
    return {
        "run_throughput": fused["experiment_passes_per_second"]
        / best["experiment_passes_per_second"],
        "best_alternative": best["name"],
        "end_to_end_throughput": fused["end_to_end_experiment_passes_per_second"]
        / best_e2e["end_to_end_experiment_passes_per_second"],
        "best_alternative_end_to_end": best_e2e["name"],
        # Per round of repeats (the variants ran one after another in each): how the
        # ratio moves with the machine's speed.
        "run_throughput_each_repeat": [
            b / f
            for f, b in zip(
                fused["run_seconds_each_repeat"], best["run_seconds_each_repeat"], strict=True
            )
        ],
    }


def strategy_counts(used: list[str]) -> list[str]:
    """`["g1:vmap", "g2:vmap", "g3:map"]` -> `["vmap x2", "map x1"]`."""
    names = [u.split(":", 1)[1] for u in used]
    return [f"{name} x{names.count(name)}" for name in dict.fromkeys(names)]


def to_markdown(result: dict, info: dict, command: str) -> str:
    """One table of the variants and the fused / best-alternative ratio."""
    s, ratio = result["settings"], result["fused_over_best_alternative"]
    rows = [
        [
            v["name"],
            v["programs"],
            v["setup_seconds"],
            v["compile_seconds"],
            v["run_seconds"],
            ", ".join(f"{t:.3g}" for t in v["run_seconds_each_repeat"]),
            v["experiment_passes_per_second"],
            v["end_to_end_experiment_passes_per_second"],
            v["max_abs_difference_vs_fused"]["errors"],
            v["max_abs_difference_vs_fused"]["control"],
        ]
        for v in result["variants"]
    ]
    strategies = "; ".join(
        f"{v['name']}: {', '.join(strategy_counts(v['strategies']))}" for v in result["variants"]
    )
    return "\n".join(
        [
            "# Whole grid-world sweep: fused program vs alternatives\n",
            common.machine_markdown(info, command),
            "## Method\n",
            f"{result['method']}\n",
            "## Results\n",
            f"{s['configurations']} configurations x {s['seeds']} seeds = {s['experiments']} "
            f"experiments, {s['passes']} passes, evaluation every {s['eval_every']}, chunks of "
            f"{s['chunk_passes']}; padded shape {s['padded_shape'][0]} hidden x horizon "
            f"{s['padded_shape'][1]}; run = best of {s['repeats']} repeats.\n",
            common.markdown_table(
                [
                    "variant",
                    "programs",
                    "setup s",
                    "compile s",
                    "run s",
                    "run s, each repeat",
                    "exp-passes/s (run)",
                    "exp-passes/s (end to end)",
                    "max diff errors",
                    "max diff control",
                ],
                rows,
            ),
            f"Strategies: {strategies}.\n",
            "Fused only (`--fused-only`).\n"
            if ratio is None
            else f"Fused / best alternative: **{ratio['run_throughput']:.2f}x** run throughput "
            f"(vs {ratio['best_alternative']}; in each round of repeats: "
            f"{', '.join(f'{r:.2f}x' for r in ratio['run_throughput_each_repeat'])}), "
            f"{ratio['end_to_end_throughput']:.2f}x end to end "
            f"(vs {ratio['best_alternative_end_to_end']}).\n",
        ]
    )


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="seconds: a 4-configuration toy grid, 2 seeds, 20 passes "
        "(writes to a temporary folder unless --out)",
    )
    parser.add_argument("--out", type=Path, help="output folder (default results/benchmarks)")
    count = common.positive_int
    parser.add_argument("--seeds", type=count, help="default 4; smoke 2")
    parser.add_argument("--passes", type=count, help="default 400; smoke 20")
    parser.add_argument("--eval-every", type=count, help="default 100; smoke 10")
    parser.add_argument("--chunk-passes", type=count, help="default 200; smoke 10")
    parser.add_argument(
        "--repeats",
        type=count,
        help="timed runs of every variant, taking turns; the best counts (default 3; smoke: 1)",
    )
    parser.add_argument(
        "--name",
        default="sweep",
        help="base name of the output files (default sweep: sweep.json, .md)",
    )
    parser.add_argument(
        "--fused-only",
        action="store_true",
        help="time the fused program alone (e.g. to compare --eval-every)",
    )
    parser.add_argument(
        "--padded-strategies",
        type=lambda t: t.split(","),
        help="strategies of the padded variant, comma-separated (default vmap,auto; smoke: vmap)",
    )
    args = parser.parse_args(argv)
    common.fill_defaults(args, SMOKE if args.smoke else DEFAULTS)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = make_config(args)
    except config_lib.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return common.run_and_write(
        args.name,
        common.output_folder(args.out, args.smoke),
        lambda: benchmark(args, cfg),
        to_markdown,
    )


if __name__ == "__main__":
    sys.exit(main())
