"""Where the two-device efficiency of faithful training goes: each shape's batch trained
on one device, as the two devices' shares in two processes, and sharded over two devices.

    python benchmarks/two_devices.py               # grid world -> results/benchmarks/
    python benchmarks/two_devices.py --world sonar # -> results/benchmarks/two_devices_sonar.*
    python benchmarks/two_devices.py --smoke       # seconds, into a temporary folder

Per shape, four kinds of run of the training program of `train_step.py` (the same group
of experiments, logs and passes; each with the strategy `auto` picks for its own batch and
devices) are timed in turns, `--repeats` rounds, one chunk each:

* whole: the whole batch on one device, as the efficiency's baseline;
* halves in turn: each device's share of the batch (experiments `d, d + 2, ...`, as the
  sharded program deals them out) on one device, in its own process, the other idle;
* halves at once: both shares, each in its own process, started together;
* sharded: the whole batch sharded over the two devices, as the sweep runs it.

With `t` the best round's wall time of each (halves at once: the later of the two to
finish), the efficiency `t_whole / (2 t_sharded)` is exactly the product of three factors:

* batch `t_whole / (t_half0 + t_half1)`: one program over the whole batch against two over
  its halves, one after the other, on one core (the cost of halving the batch);
* cores `(t_half0 + t_half1) / (2 t_at_once)`: two processes on two cores against one
  core (what two busy cores, and any imbalance of the halves, cost each other);
* sharding `t_at_once / t_sharded`: one program on two devices against two processes.

The factors mean this only where a one-device program keeps about one core busy
(`train_step.md`'s cores busy: the grid world's programs on the Xeon, not its `vmap` ones
on the EPYC). Where XLA splits a one-device program's large fusions over both cores (most
sonar programs), two such processes at once contend for the cores, which lowers *cores*
and raises *sharding* by as much.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import sys
import time

import common  # before jax: it forces the CPU device count

common.force_cpu_devices(2)

import jax  # noqa: E402
import train_step  # noqa: E402

from jaxloc.runtime.program import auto_strategies, device_order  # noqa: E402

FACTORS = ("batch", "cores", "sharding")


def halves(group):
    """The two devices' shares of `group`, as the 2-device program deals them out (an odd
    batch repeats its last experiment, as the program pads it)."""
    order = device_order(group.size, 2).reshape(2, -1)
    return [
        dataclasses.replace(group, rows={k: v[rows] for k, v in group.rows.items()})
        for rows in order
    ]


def start_program(args, plan, group, n_devices: int):
    """`(program, states, strategy)`: compiled and run once untimed (`train_step.prepare`),
    under `--strategy` or what `auto` picks for this batch and device count."""
    world = train_step.WORLDS[args.world]
    strategy = (
        args.strategy
        or auto_strategies(
            world.experiment, train_step.one_group_plan(plan, group), "cpu", n_devices
        )[0]
    )
    run = train_step.prepare(world, plan, group, strategy, jax.devices()[:n_devices])
    return run["program"], run["states"], strategy


def timed_chunk(program, states):
    start = time.perf_counter()
    states, _ = program.chunk(states, 0)
    return states, time.perf_counter() - start


def shape_group(args, shape):
    plan = train_step.WORLDS[args.world].make_plan(args.seeds, args.passes)
    group = next(g for g in plan.groups if (g.static.hidden, g.static.horizon) == shape)
    return plan, group


def half_worker(args, shape, index: int, barrier, results) -> None:
    """One device's share in its own process: run alone in phase `2 + index` and at once
    with the other share in phase 4 of every round (phases are separated by `barrier`)."""
    plan, group = shape_group(args, shape)
    program, states, strategy = start_program(args, plan, halves(group)[index], 1)
    alone, at_once = [], []
    barrier.wait()  # every program is ready
    for _ in range(args.repeats):
        for phase in range(5):
            barrier.wait()
            if phase in (2 + index, 4):
                states, seconds = timed_chunk(program, states)
                (alone if phase != 4 else at_once).append(seconds)
    results.put((index, strategy, alone, at_once))


def time_shape(args, shape, context) -> dict:
    """One round = five phases: whole, sharded, half 0 alone, half 1 alone, halves at once."""
    # A process that fails breaks the barrier for the others instead of hanging them.
    barrier, results = context.Barrier(3, timeout=600), context.Queue()
    workers = [
        context.Process(target=half_worker, args=(args, shape, i, barrier, results))
        for i in range(2)
    ]
    for worker in workers:
        worker.start()
    plan, group = shape_group(args, shape)
    runs = {
        "whole": start_program(args, plan, group, 1),
        "sharded": start_program(args, plan, group, 2),
    }
    states = {name: run[1] for name, run in runs.items()}
    times = {"whole": [], "sharded": []}
    barrier.wait()
    for _ in range(args.repeats):
        for phase in range(5):
            barrier.wait()
            name = {0: "whole", 1: "sharded"}.get(phase)
            if name:
                states[name], seconds = timed_chunk(runs[name][0], states[name])
                times[name].append(seconds)
    half = {}
    for _ in workers:
        index, strategy, alone, at_once = results.get(timeout=600)
        half[index] = {"strategy": strategy, "alone": alone, "at_once": at_once}
    for worker in workers:
        worker.join()
        if worker.exitcode != 0:
            raise RuntimeError(f"a half-batch process failed (exit code {worker.exitcode})")
    return summarize_shape(shape, group.size, runs, times, half)


def summarize_shape(shape, size, runs, times, half) -> dict:
    t_whole, t_sharded = min(times["whole"]), min(times["sharded"])
    t_halves = min(half[0]["alone"]) + min(half[1]["alone"])
    t_at_once = min(max(a, b) for a, b in zip(half[0]["at_once"], half[1]["at_once"]))
    factors = {
        "batch": t_whole / t_halves,
        "cores": t_halves / (2 * t_at_once),
        "sharding": t_at_once / t_sharded,
    }
    return {
        "hidden": shape[0],
        "horizon": shape[1],
        "experiments": size,
        "strategies": {
            "whole": runs["whole"][2],
            "half": half[0]["strategy"],
            "sharded": runs["sharded"][2],
        },
        "run_seconds": {
            "whole": times["whole"],
            "sharded": times["sharded"],
            "half0_alone": half[0]["alone"],
            "half1_alone": half[1]["alone"],
            "half0_at_once": half[0]["at_once"],
            "half1_at_once": half[1]["at_once"],
        },
        "best_seconds": {
            "whole": t_whole,
            "halves_in_turn": t_halves,
            "halves_at_once": t_at_once,
            "sharded": t_sharded,
        },
        "efficiency": t_whole / (2 * t_sharded),
        "factors": factors,
    }


def benchmark(args) -> dict:
    context = multiprocessing.get_context("spawn")
    rows = []
    for shape in args.shapes:
        row = time_shape(args, shape, context)
        print(
            f"{shape[0]}x{shape[1]}: efficiency {row['efficiency']:.3f} = "
            + " x ".join(f"{k} {v:.3f}" for k, v in row["factors"].items()),
            flush=True,
        )
        rows.append(row)
    return {
        "benchmark": "two_devices",
        "method": " ".join(__doc__.split("\n\n", 2)[2].split()),
        "settings": {
            "smoke": args.smoke,
            "world": args.world,
            "seeds": args.seeds,
            "passes_per_run": args.passes,
            "repeats": args.repeats,
            "strategy": args.strategy or "auto",
            "experiments": train_step.WORLDS[args.world].experiments.format(seeds=args.seeds),
        },
        "results": rows,
    }


def to_markdown(result: dict, info: dict, command: str) -> str:
    s = result["settings"]
    rows = [
        [
            r["hidden"],
            r["horizon"],
            f"{r['strategies']['whole']} / {r['strategies']['half']} / "
            f"{r['strategies']['sharded']}",
            *(
                1e3 * r["best_seconds"][k]
                for k in ("whole", "halves_in_turn", "halves_at_once", "sharded")
            ),
            r["efficiency"],
            *(r["factors"][k] for k in FACTORS),
        ]
        for r in result["results"]
    ]
    return "\n".join(
        [
            "# Two-device efficiency of training, taken apart\n",
            common.machine_markdown(info, command),
            f"Method: {result['method']}\n",
            f"{result['results'][0]['experiments']} experiments per shape ({s['experiments']}), "
            f"{s['passes_per_run']} passes per run, best of {s['repeats']} rounds.\n",
            "## Milliseconds per chunk (best round) and the factors of the efficiency\n",
            common.markdown_table(
                [
                    "hidden",
                    "horizon",
                    "strategy (whole / half / sharded)",
                    "whole 1d",
                    "halves in turn",
                    "halves at once",
                    "sharded 2d",
                    "efficiency",
                    *FACTORS,
                ],
                rows,
            ),
        ]
    )


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    train_step.add_world_arguments(parser, "one shape, 2 seeds, 2 passes, 2 rounds")
    parser.add_argument(
        "--strategy",
        help="one batch strategy for every run (default: auto's "
        "pick for each run's batch and devices)",
    )
    parser.add_argument(
        "--repeats", type=common.positive_int, help="timed rounds (default 7; smoke 2)"
    )
    args = parser.parse_args(argv)
    train_step.world_defaults(parser, args, repeats=7)
    if args.strategy:
        train_step.check_strategy(parser, args.strategy)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    name = {"grid_world": "two_devices", "sonar": "two_devices_sonar"}[args.world]
    return common.run_and_write(
        name, common.output_folder(args.out, args.smoke), lambda: benchmark(args), to_markdown
    )


if __name__ == "__main__":
    sys.exit(main())
