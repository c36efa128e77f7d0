"""Microseconds per experiment-step of faithful training, per shape, batch strategy and
device count, against the plain-NumPy reference measured in the same run.

    python benchmarks/train_step.py                # grid world -> results/benchmarks/train_step.*
    python benchmarks/train_step.py --world sonar  # -> results/benchmarks/train_step_sonar.*
    python benchmarks/train_step.py --smoke        # seconds, into a temporary folder

What is timed is the real runner: a `jaxloc.runtime.program.Program` over one shape group of the
sweep's plan (grid world: 3 training-log counts x `--seeds` seeds = 30 experiments by
default, real teacher logs; sonar: `--seeds` experiments on the teacher's training drive
coded by the autoencoder), whose per-experiment block is the training half of the sweep's
block (`elman.train_passes` over `eval_every` passes, cycling through the training logs)
with the evaluation left out. So the timings include the batch strategy
(`jaxloc.runtime.program._apply`), the `shard_map` over the devices (`--devices`: 1 and 2 CPU
devices by default, 1 on an accelerator), buffer donation and
the host round trip of one chunk, but no evaluation. One chunk = `--passes` passes of
every experiment. The programs of one shape (every strategy on each device count) are
all compiled ahead of time (compile time reported separately) and run once untimed; then
`--repeats` rounds run each of them once, in turns that start one program further along
each round, so that a slow spell of the machine falls on all of them alike. The best
round of each program counts. A time per experiment-step is the chunk's
wall time divided by the number of updating steps it performs (sum over experiments and
passes of `length - 1` of the log trained on), so with 2 devices it is the combined
throughput of both. Cores busy is the process's CPU time over the wall time of a run
(the median of the rounds): how many cores a program kept working. The NumPy reference
trains on the same kind of log (for the sonar, the first experiment's training drive).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import re
import statistics
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path

import common  # before jax: it forces the CPU device count

common.force_cpu_devices(2)

import jax  # noqa: E402
import numpy as np  # noqa: E402
import numpy_reference  # noqa: E402

from jaxloc.experiments import common as exp_common  # noqa: E402
from jaxloc.experiments import grid_world, sonar  # noqa: E402
from jaxloc.models import elman  # noqa: E402
from jaxloc.runtime.plan import Group, Plan  # noqa: E402
from jaxloc.runtime.program import Program, auto_strategies, parse_strategy  # noqa: E402

TRAIN_LOGS = (1, 10, 100)


def grid_logs(row, data):
    return (
        data["train_x"][row["seed"]],
        data["train_len"][row["seed"]],
        row["train_logs"],
        grid_world.longest_log(data) - 1,
    )


def sonar_logs(row, data):
    return data["training_x"][None], data["training_len"][None], 1, None


def train_only(experiment, logs) -> types.SimpleNamespace:
    """`experiment` with its evaluation removed: the same `init`, and a block of
    `eval_every` faithful passes over `logs(row, data) = (x [L, T, d], len [L], n_logs,
    steps)` (as the sweep trains) that returns `(state, [mean training loss])`."""

    def block(spec, state, row, data, eval_index):
        x, length, n_logs, steps = logs(row, data)
        params, velocity, losses = elman.train_passes(
            state["params"],
            state["velocity"],
            x,
            length,
            spec.eval_every,
            first_pass=state["passes"],
            n_logs=n_logs,
            lr=row["lr"],
            momentum=row["momentum"],
            steps=steps,
        )
        passes = state["passes"] + spec.eval_every
        return {"params": params, "velocity": velocity, "passes": passes}, losses.mean()[None]

    return types.SimpleNamespace(init=experiment.init, block=block)


def grid_plan(seeds: int, passes: int) -> Plan:
    """The grid-world plan (six shape groups of 3 x `seeds` experiments, real teacher logs)
    with one block of `passes` passes per chunk."""
    sweep = exp_common.SweepSection(
        seeds=seeds, passes=passes, eval_every=passes, chunk_passes=passes
    )
    grid = grid_world.GridSection(horizons=(1, 10), hidden=(20, 40, 80), train_logs=TRAIN_LOGS)
    plan = grid_world.make_plan(grid_world.Config(sweep=sweep, grid=grid))
    # Training alone costs the same for every training-log count (one trip count per
    # batch), so `auto` need not keep the counts apart as it does for the sweep's block.
    return dataclasses.replace(
        plan, groups=tuple(dataclasses.replace(group, cost_column=None) for group in plan.groups)
    )


def sonar_plan(seeds: int, passes: int) -> Plan:
    """The sonar plan (six shape groups of `seeds` experiments) with one block of `passes`
    passes per chunk. The autoencoder trains 1,000 passes instead of 10,000: the codes'
    values do not change the cost of a step."""
    sweep = exp_common.SweepSection(
        seeds=seeds, passes=passes, eval_every=passes, chunk_passes=passes
    )
    abstraction = sonar.AbstractionSection(passes=1000, eval_every=1000)
    return sonar.make_plan(sonar.Config(sweep=sweep, abstraction=abstraction))


@dataclasses.dataclass(frozen=True)
class World:
    """One world's shapes (hidden, horizon), strategies, plan and training logs."""

    shapes: tuple[tuple[int, int], ...]
    strategies: tuple[str, ...]
    make_plan: Callable[[int, int], Plan]
    experiment: types.SimpleNamespace
    logs: Callable
    train_len: str  # the data entry with the training logs' lengths
    seeds: int
    passes: int
    result_name: str
    experiments: str  # how a group is made up, for the report


WORLDS = {
    "grid_world": World(
        shapes=tuple((h, n) for n in (1, 10) for h in (20, 40, 80)),
        strategies=("vmap", "vmap+1", "map", "chunk2", "chunk5", "chunk15"),
        make_plan=grid_plan,
        experiment=train_only(grid_world, grid_logs),
        logs=grid_logs,
        train_len="train_len",
        seeds=10,
        passes=20,
        result_name="train_step",
        experiments=f"train logs {list(TRAIN_LOGS)} x {{seeds}} seeds",
    ),
    # Sonar: 10 passes per chunk. With 2, a 1-step shape's chunk took 9-17 ms on two
    # devices, and in such short chunks, timed in turns, two devices ran up to 1.7x slower
    # per step than in longer ones (results/benchmarks/sonar_chunk_length/).
    "sonar": World(
        shapes=tuple((h, n) for n in (1, 80) for h in (20, 40, 80)),
        strategies=("vmap", "map", "chunk5"),
        make_plan=sonar_plan,
        experiment=train_only(sonar, sonar_logs),
        logs=sonar_logs,
        train_len="training_len",
        seeds=10,
        passes=10,
        result_name="train_step_sonar",
        experiments="{seeds} seeds on the training drive",
    ),
}


def steps_per_chunk(world: World, group: Group, data, passes: int, chunk: int) -> int:
    """Updating steps of every experiment of `group` during chunk number `chunk`."""
    total = 0
    for i in range(group.size):
        row = {name: column[i] for name, column in group.rows.items()}
        _, length, n_logs, _ = world.logs(row, data)
        logs = np.arange(chunk * passes, (chunk + 1) * passes) % n_logs
        total += int(np.maximum(np.asarray(length)[logs] - 1, 0).sum())
    return total


def one_group_plan(plan: Plan, group: Group) -> Plan:
    """`plan` with `group` as its only group."""
    return dataclasses.replace(plan, groups=(group,))


def prepare(world: World, plan: Plan, group: Group, strategy: str, devices) -> dict:
    """Build, compile (ahead of time) and run once untimed one chunk program of training of
    `group` under `strategy` on `devices`."""
    start = time.perf_counter()
    program = Program(world.experiment, one_group_plan(plan, group), [strategy], devices=devices)
    states = jax.block_until_ready(program.init())
    setup = time.perf_counter() - start
    compile_seconds = program.compile(states)
    start = time.perf_counter()
    states, values = program.chunk(states, 0)
    first_run = time.perf_counter() - start
    return {
        "program": program,
        "states": states,
        "values": values,
        "times": [],
        "cpu_times": [],
        "fingerprint": program_fingerprint(program.compiled_text()),
        "setup_seconds": setup,
        "compile_seconds": compile_seconds,
        "first_run_seconds": first_run,
    }


def program_fingerprint(hlo: str) -> list[str]:
    """The instructions of an optimized HLO module, sorted, without metadata and without
    the numbers XLA appends to names: two programs with the same fingerprint differ only in
    names and in the order of independent instructions."""
    lines = [line for line in hlo.splitlines() if re.match(r"\s*(ROOT )?%|ENTRY ", line)]
    lines = [re.sub(r", metadata=\{[^}]*\}", "", line) for line in lines]

    def unnumbered(name: re.Match) -> str:
        return re.sub(r"\.\d+|(?<=region)_\d+", "", name[0])

    return sorted(re.sub(r"\b[A-Za-z_][\w.\-]*", unnumbered, line) for line in lines)


def time_shape(
    world: World, plan: Plan, group: Group, strategies, repeats: int, counts
) -> dict[tuple[str, int], dict]:
    """Every (strategy, device count) program of one shape, timed in turns: all are
    prepared first, then each of `repeats` rounds runs every program once, starting one
    further along the list each round, so that a slow spell of the machine falls on all of
    them alike instead of on whichever was being timed then."""
    keys = [(strategy, count) for strategy in strategies for count in counts]
    runs = {key: prepare(world, plan, group, key[0], jax.devices()[: key[1]]) for key in keys}
    # Every program is at the same chunk in a round, so they all perform the same steps.
    steps = [
        steps_per_chunk(world, group, plan.data, plan.passes, round_ + 1)
        for round_ in range(repeats)
    ]
    for round_ in range(repeats):
        for i in range(len(keys)):
            run = runs[keys[(i + round_) % len(keys)]]
            start, cpu_start = time.perf_counter(), time.process_time()
            run["states"], run["values"] = run["program"].chunk(run["states"], 0)
            run["times"].append(time.perf_counter() - start)
            run["cpu_times"].append(time.process_time() - cpu_start)
    timings = {}
    for key, run in runs.items():
        if not np.all(np.isfinite(run["values"][0])):
            raise FloatingPointError(f"non-finite training loss in {group.name} / {key[0]}")
        per_step = [t / n for t, n in zip(run["times"], steps, strict=True)]
        timings[key] = {
            "setup_seconds": run["setup_seconds"],
            "compile_seconds": run["compile_seconds"],
            "first_run_seconds": run["first_run_seconds"],
            "run_seconds": run["times"],
            "experiment_steps_per_run": steps,
            "us_per_step": 1e6 * min(per_step),
            "us_per_step_median": 1e6 * statistics.median(per_step),
            # CPU seconds of the whole process per wall second: how many cores it kept busy.
            "cores_busy": statistics.median(
                c / t for c, t in zip(run["cpu_times"], run["times"], strict=True)
            ),
            "same_program_as_vmap": run["fingerprint"] == runs[("vmap", key[1])]["fingerprint"]
            if ("vmap", key[1]) in runs
            else None,
        }
    return timings


def time_numpy(shapes, passes: int, log) -> list[dict]:
    """`numpy_reference.time_train_step` on `log = (x, length)` in float32 and float64 for
    every shape."""
    rows = []
    for hidden, horizon in shapes:
        row = {"hidden": hidden, "horizon": horizon}
        for dtype in (np.float32, np.float64):
            seconds = numpy_reference.time_train_step(hidden, horizon, dtype, passes, log=log)
            row[f"{np.dtype(dtype).name}_us_per_step"] = 1e6 * seconds
        rows.append(row)
    return rows


def benchmark(args) -> dict:
    """Every (shape, strategy, device count), then the NumPy reference."""
    world = WORLDS[args.world]
    plan = world.make_plan(args.seeds, args.passes)
    groups = {(g.static.hidden, g.static.horizon): g for g in plan.groups}
    counts, rows = args.devices, []
    for (hidden, horizon), strategy, count in itertools.product(
        args.shapes, args.strategies, counts
    ):
        common.refuse_unrunnable(
            one_group_plan(plan, groups[(hidden, horizon)]), strategy, count, "--strategies"
        )
    for hidden, horizon in args.shapes:
        timings = time_shape(
            world, plan, groups[(hidden, horizon)], args.strategies, args.repeats, counts
        )
        for strategy in args.strategies:
            row = {
                "hidden": hidden,
                "horizon": horizon,
                "strategy": strategy,
                "devices": {str(c): timings[(strategy, c)] for c in counts},
            }
            us = [row["devices"][str(c)]["us_per_step"] for c in counts]
            if counts == (1, 2):
                row["two_device_efficiency"] = us[0] / (2 * us[1])
            print(
                f"hidden {hidden:>2} horizon {horizon:>2} {strategy:>7}: "
                + ", ".join(f"{t:8.3f} us/step on {c}" for t, c in zip(us, counts)),
                flush=True,
            )
            rows.append(row)
    first = {name: column[0] for name, column in plan.groups[0].rows.items()}
    x, length, _, _ = world.logs(first, plan.data)
    numpy_rows = time_numpy(args.shapes, args.numpy_passes, (np.asarray(x[0]), int(length[0])))
    auto, platform = {}, jax.devices()[0].platform
    for hidden, horizon in args.shapes:
        one_group = one_group_plan(plan, groups[(hidden, horizon)])
        auto[f"{hidden}x{horizon}"] = auto_strategies(
            world.experiment, one_group, platform, counts[-1]
        )[0]
    return {
        "benchmark": "train_step",
        "method": " ".join(__doc__.split("\n\n", 2)[2].split()),
        "settings": {
            "smoke": args.smoke,
            "world": args.world,
            "seeds": args.seeds,
            "experiments": world.experiments.format(seeds=args.seeds),
            "experiments_per_shape": groups[args.shapes[0]].size,
            "passes_per_run": args.passes,
            "repeats": args.repeats,
            "numpy_passes": args.numpy_passes,
            "mean_log_length": float(np.mean(plan.data[world.train_len])),
            "strategies": list(args.strategies),
            "platform": platform,
            "device_counts": list(counts),
            "auto_strategy": auto,
        },
        "results": rows,
        "numpy": numpy_rows,
        "summary": summarize(rows, numpy_rows, auto, counts),
    }


# A one-device program that keeps at most this many cores busy counts as a one-core one;
# XLA splits the large kernels of others over the cores.
ONE_CORE_BUSY = 1.3


def one_core_split(shape_rows: list[dict], best_1: float, best_2: float) -> dict | None:
    """The whole machine's two-device efficiency `best_1 / (2 best_2)` as the product of
    `scaling / threads_gain`, from the fastest one-device program that keeps about one core
    busy (`ONE_CORE_BUSY`; None if none does): *threads gain*, how much faster the best
    one-device program is than that one-core one (XLA's threads on one device), and
    *scaling*, the two-device time against half the one-core one's. With two devices at
    exactly twice the one-core program (scaling 1) the efficiency is `1 / threads_gain`."""
    one_core = [r for r in shape_rows if r["devices"]["1"]["cores_busy"] <= ONE_CORE_BUSY]
    if not one_core:
        return None
    fastest = min(one_core, key=lambda r: r["devices"]["1"]["us_per_step"])
    us = fastest["devices"]["1"]["us_per_step"]
    return {
        "strategy": fastest["strategy"],
        "us_per_step": us,
        "threads_gain": us / best_1,
        "scaling": us / (2 * best_2),
    }


def summarize(
    rows: list[dict], numpy_rows: list[dict], auto: dict[str, str], counts: tuple[int, ...]
) -> list[dict]:
    """Per shape: the best strategy on each device count, the speed-up over NumPy, the
    whole machine's two-device efficiency (best on 1 device against best on 2; with both
    counts), and how the strategy `auto` picks for the most devices compares with the best
    there."""
    out = []
    for ref in numpy_rows:
        shape_rows = [
            r for r in rows if (r["hidden"], r["horizon"]) == (ref["hidden"], ref["horizon"])
        ]
        entry = dict(ref)
        for count in counts:
            best = min(shape_rows, key=lambda r, c=str(count): r["devices"][c]["us_per_step"])
            us = best["devices"][str(count)]["us_per_step"]
            entry[f"best_{count}_device"] = {
                "strategy": best["strategy"],
                "us_per_step": us,
                "same_program_as_vmap": best["devices"][str(count)]["same_program_as_vmap"],
                "speedup_vs_numpy_float32": ref["float32_us_per_step"] / us,
                "speedup_vs_numpy_float64": ref["float64_us_per_step"] / us,
            }
        best = [entry[f"best_{c}_device"]["us_per_step"] for c in counts]
        if counts == (1, 2):
            entry["best_two_device_efficiency"] = best[0] / (2 * best[1])
            entry["one_core"] = one_core_split(shape_rows, *best)
        picked = auto[f"{ref['hidden']}x{ref['horizon']}"]
        timed = [r for r in shape_rows if r["strategy"] == picked]
        entry["auto"] = {
            "strategy": picked,
            "devices": counts[-1],
            "us_per_step": None,
            "over_best": None,
        }
        if timed:
            us = timed[0]["devices"][str(counts[-1])]["us_per_step"]
            entry["auto"].update(us_per_step=us, over_best=us / best[-1])
        out.append(entry)
    return out


def to_markdown(result: dict, info: dict, command: str) -> str:
    """Tables: us per step, (with 1 and 2 devices) two-device efficiency, cores busy,
    compile seconds, and the per-shape summary."""
    settings = result["settings"]
    strategies, counts = settings["strategies"], tuple(settings["device_counts"])
    both = counts == (1, 2)
    numpy_by_shape = {(r["hidden"], r["horizon"]): r for r in result["numpy"]}
    by_key = {(r["hidden"], r["horizon"], r["strategy"]): r for r in result["results"]}
    shapes = list(numpy_by_shape)
    cols = [f"{s} {c}d" for s in strategies for c in counts]

    def grid(field: str) -> list[list]:
        return [
            [h, n]
            + [by_key[(h, n, s)]["devices"][str(c)][field] for s in strategies for c in counts]
            for h, n in shapes
        ]

    us_rows = [
        row
        + [
            numpy_by_shape[tuple(row[:2])]["float32_us_per_step"],
            numpy_by_shape[tuple(row[:2])]["float64_us_per_step"],
        ]
        for row in grid("us_per_step")
    ]
    eff_rows = (
        [
            [h, n] + [by_key[(h, n, s)]["two_device_efficiency"] for s in strategies]
            for h, n in shapes
        ]
        if both
        else []
    )

    def label(best: dict) -> str:
        same = best["strategy"] != "vmap" and best["same_program_as_vmap"]
        return f"{best['strategy']} (= vmap)" if same else best["strategy"]

    last = counts[-1]
    summary_rows = []
    for e in result["summary"]:
        row = [e["hidden"], e["horizon"]]
        for c in counts:
            row += [label(e[f"best_{c}_device"]), e[f"best_{c}_device"]["us_per_step"]]
        row += [e["best_two_device_efficiency"]] if both else []
        row += [
            e[f"best_{last}_device"]["speedup_vs_numpy_float32"],
            e[f"best_{last}_device"]["speedup_vs_numpy_float64"],
            e["auto"]["strategy"],
            "not timed" if e["auto"]["over_best"] is None else e["auto"]["over_best"],
        ]
        summary_rows.append(row)
    summary_headers = ["hidden", "horizon"]
    for c in counts:
        summary_headers += [f"best {c}d", f"us {c}d"]
    summary_headers += (["efficiency"] if both else []) + [
        f"x numpy f32 ({last}d)",
        f"x numpy f64 ({last}d)",
        "auto picks",
        "auto / best",
    ]
    same = sorted(
        {
            f"{strategy} {c}d"
            for (_, _, strategy), row in by_key.items()
            if strategy != "vmap"
            for c in counts
            if row["devices"][str(c)]["same_program_as_vmap"]
        }
    )
    same_line = (
        f"Compiled to the same program as `vmap` on as many devices (the optimized "
        f"HLO differs only in names and in the order of independent instructions), "
        f"for at least one shape: {', '.join(same)}. Their timings differ only by "
        f"the machine's noise.\n"
        if same
        else ""
    )
    split_rows = (
        [
            [e["hidden"], e["horizon"]]
            + (
                ["none"] * 5
                if e["one_core"] is None
                else [
                    e["one_core"]["strategy"],
                    e["one_core"]["us_per_step"],
                    e["one_core"]["threads_gain"],
                    e["one_core"]["scaling"],
                    1 / e["one_core"]["threads_gain"],
                ]
            )
            + [e["best_two_device_efficiency"]]
            for e in result["summary"]
        ]
        if both
        else []
    )
    efficiency = (
        [
            "## Two-device efficiency t1 / (2 t2)\n",
            common.markdown_table(["hidden", "horizon", *strategies], eff_rows),
            "## The whole machine's efficiency, taken apart\n",
            "Against the fastest one-device program that keeps about one core busy (at most "
            f"{ONE_CORE_BUSY} cores): *threads gain* = its time over the best one-device "
            "time (how much XLA's threads speed up one device); *scaling* = its time over twice "
            "the best two-device time. The efficiency (best on 1 device against best on 2) is "
            "scaling / threads gain, so with two devices exactly twice as fast as the one-core "
            "program it would be 1 / threads gain.\n",
            common.markdown_table(
                [
                    "hidden",
                    "horizon",
                    "one-core 1d",
                    "us",
                    "threads gain",
                    "scaling",
                    "1 / threads gain",
                    "efficiency",
                ],
                split_rows,
            ),
        ]
        if both
        else []
    )
    return "\n".join(
        [
            "# Training step: microseconds per experiment-step\n",
            common.machine_markdown(info, command),
            f"Method: {result['method']}\n",
            f"{settings['experiments_per_shape']} experiments per shape "
            f"({settings['experiments']}), {settings['passes_per_run']} passes per timed run,"
            f" best of {settings['repeats']} runs; NumPy: {settings['numpy_passes']} passes, one "
            f"log; mean log length {settings['mean_log_length']:.1f} steps.\n",
            f"## Microseconds per experiment-step (best of runs; `Nd` = N {settings['platform']} "
            "devices)\n",
            common.markdown_table(["hidden", "horizon", *cols, "numpy f32", "numpy f64"], us_rows),
            *efficiency,
            "## Cores busy (CPU seconds per wall second of the process, median of runs)\n",
            common.markdown_table(["hidden", "horizon", *cols], grid("cores_busy")),
            "## Compile seconds (chunk program, ahead of time)\n",
            common.markdown_table(["hidden", "horizon", *cols], grid("compile_seconds")),
            "## Best strategy per shape\n",
            (
                "Efficiency here is the whole machine's: the best on 1 device against the best on "
                "2. "
                if both
                else ""
            )
            + f"`auto / best` is the time of the strategy `auto` picks for {last} "
            f"device{'s' if last > 1 else ''} over the best one's.\n",
            *([same_line] if same_line else []),
            common.markdown_table(summary_headers, summary_rows),
        ]
    )


def parse_shape(text: str) -> tuple[int, int]:
    """`"80x10"` -> `(80, 10)` (hidden x horizon)."""
    try:
        hidden, horizon = text.lower().split("x")
        return int(hidden), int(horizon)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a HIDDENxHORIZON shape: {text!r}") from None


def parse_shapes(text: str) -> list[tuple[int, int]]:
    return [parse_shape(s) for s in text.split(",")]


def add_world_arguments(parser: argparse.ArgumentParser, smoke: str) -> None:
    """`--world`, `--smoke` (`smoke`: what it runs), `--out`, `--shapes`, `--seeds`,
    `--passes` (this script's and `two_devices.py`'s); `world_defaults` fills them in."""
    parser.add_argument(
        "--world",
        choices=sorted(WORLDS),
        default="grid_world",
        help="whose shapes and logs (default grid_world)",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help=f"seconds: {smoke} (writes to a temporary folder unless --out)",
    )
    parser.add_argument("--out", type=Path, help="output folder (default results/benchmarks)")
    parser.add_argument(
        "--shapes",
        type=parse_shapes,
        help="comma-separated HIDDENxHORIZON (default: all six of the world)",
    )
    parser.add_argument(
        "--seeds",
        type=common.positive_int,
        help="seeds (grid world: per training-log count; default 10)",
    )
    parser.add_argument(
        "--passes",
        type=common.positive_int,
        help="passes per timed run (default: grid world 20, sonar 10)",
    )


def world_defaults(
    parser: argparse.ArgumentParser, args: argparse.Namespace, repeats: int
) -> World:
    """Fill in what `add_world_arguments` added and `--repeats` (`repeats`; smoke: the
    first shape, 2 seeds, 2 passes, 2 repeats) where not given, refuse unknown shapes, and
    return the world."""
    world = WORLDS[args.world]
    if args.smoke:
        common.fill_defaults(
            args, {"shapes": [world.shapes[0]], "seeds": 2, "passes": 2, "repeats": 2}
        )
    common.fill_defaults(
        args,
        {
            "shapes": list(world.shapes),
            "seeds": world.seeds,
            "passes": world.passes,
            "repeats": repeats,
        },
    )
    unknown = [s for s in args.shapes if s not in world.shapes]
    if unknown:
        parser.error(f"unknown shape {unknown[0]} ({args.world} shapes: {world.shapes})")
    return world


def parse_device_counts(text: str) -> tuple[int, ...]:
    """`"1,2"` -> `(1, 2)`: distinct positive counts, ascending."""
    try:
        counts = tuple(sorted({int(c) for c in text.split(",")}))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of device counts: {text!r}") from None
    if counts[0] < 1:
        raise argparse.ArgumentTypeError(f"device counts must be at least 1: {text!r}")
    return counts


def check_strategy(parser: argparse.ArgumentParser, strategy: str) -> None:
    try:
        parse_strategy(strategy)
    except ValueError as err:
        parser.error(str(err))


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_world_arguments(parser, "one shape, two or three strategies, 2 seeds, 2 passes")
    parser.add_argument(
        "--strategies",
        type=lambda t: t.split(","),
        help="comma-separated batch strategies (default: the world's list)",
    )
    parser.add_argument(
        "--repeats", type=common.positive_int, help="timed runs (default 5; smoke 2)"
    )
    parser.add_argument(
        "--numpy-passes",
        type=common.positive_int,
        help="passes of the NumPy reference (default 5; smoke 1)",
    )
    parser.add_argument(
        "--devices",
        type=parse_device_counts,
        help="comma-separated device counts to time each program on "
        "(default: 1,2 on the CPU, 1 on an accelerator)",
    )
    args = parser.parse_args(argv)
    world = world_defaults(parser, args, repeats=5)
    available = len(jax.devices())
    args.devices = args.devices or ((1, 2) if jax.devices()[0].platform == "cpu" else (1,))
    if args.devices[-1] > available:
        parser.error(
            f"--devices asks for {args.devices[-1]} devices; this machine has "
            f"{available} ({jax.devices()[0].platform})"
        )
    if args.smoke:
        common.fill_defaults(args, {"strategies": list(world.strategies[:3]), "numpy_passes": 1})
    common.fill_defaults(args, {"strategies": list(world.strategies), "numpy_passes": 5})
    for strategy in args.strategies:
        check_strategy(parser, strategy)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    return common.run_and_write(
        WORLDS[args.world].result_name,
        common.output_folder(args.out, args.smoke),
        lambda: benchmark(args),
        to_markdown,
    )


if __name__ == "__main__":
    sys.exit(main())
