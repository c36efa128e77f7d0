"""What an evaluation of the paper-scale grid-world sweep costs, part by part, against
the training between two evaluations.

    python benchmarks/evaluation.py          # results/grid_world networks -> results/benchmarks/
    python benchmarks/evaluation.py --run DIR   # any finished run (checkpoints are not in git)
    python benchmarks/evaluation.py --smoke  # seconds, untrained toy networks, temporary folder

Each part is run as the sweep runs its blocks: one `Program` over the whole plan with
`auto_strategies`, on all CPU devices, one evaluation per chunk. The networks are the
final ones of a finished run (`--run`, its last checkpoint, its configuration), so
control attempts last as long as they do late in training. Parts:

* `training`: `eval_every` passes of faithful training (`grid_world.train`);
* `train_error`: the mean offline error over each experiment's training logs;
* `eval_set_errors`: the mean offline errors of the test, overlapping and different logs;
* `control`: the predictive-control attempts (`grid_world.control_scores`);
* `block`: `grid_world.block`, training and the whole evaluation, as the sweep runs it.

Per part: compile seconds (ahead of time) and the best of `--repeats` runs of one chunk
after an untimed one, for all experiments of the plan.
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

from jaxloc.experiments import grid_world  # noqa: E402
from jaxloc.runtime import config as config_lib  # noqa: E402
from jaxloc.runtime import runs  # noqa: E402
from jaxloc.runtime.plan import Plan  # noqa: E402
from jaxloc.runtime.program import Program, auto_strategies  # noqa: E402

DEFAULT_RUN = common.REPO / "results" / "grid_world"


def _training(spec, state, row, data, eval_index):
    state, losses = grid_world.train(spec, state, row, grid_world.seed_data_of(row, data), data)
    return state, losses.mean()[None]


def _train_error(spec, state, row, data, eval_index):
    seed_data = grid_world.seed_data_of(row, data)
    error = grid_world.mean_offline_error(
        state["params"], seed_data["train_x"], seed_data["train_len"], row["train_logs"]
    )
    return state, error[None]


def _eval_set_errors(spec, state, row, data, eval_index):
    seed_data = grid_world.seed_data_of(row, data)
    return state, jnp.stack(
        [
            grid_world.mean_offline_error(
                state["params"], seed_data[f"{s}_x"], seed_data[f"{s}_len"]
            )
            for s in grid_world.EVAL_SETS
        ]
    )


def _control(spec, state, row, data, eval_index):
    distance, completion = grid_world.control_scores(
        spec, state["params"], row, grid_world.seed_data_of(row, data), eval_index
    )
    return state, jnp.stack([distance.astype(jnp.float32), completion.astype(jnp.float32)])


@dataclasses.dataclass(frozen=True)
class Part:
    """A stand-in experiment for `Program`: `grid_world` with `block` replaced."""

    name: str
    block: object
    init = staticmethod(grid_world.init)


PARTS = (
    Part("training", _training),
    Part("train_error", _train_error),
    Part("eval_set_errors", _eval_set_errors),
    Part("control", _control),
    Part("block", grid_world.block),
)


def smoke_config() -> grid_world.Config:
    """A toy grid of two configurations, two seeds, evaluation every 10 passes."""
    cfg = grid_world.Config()
    return dataclasses.replace(
        cfg,
        sweep=dataclasses.replace(cfg.sweep, seeds=2, passes=20, eval_every=10, chunk_passes=10),
        grid=grid_world.GridSection(horizons=(1, 3), hidden=(3,), train_logs=(2,)),
        eval=dataclasses.replace(
            cfg.eval,
            test_logs=2,
            overlapping_logs=2,
            different_logs=2,
            control_attempts=4,
            control_max_steps=40,
        ),
    )


def time_part(part: Part, plan: Plan, host_states, repeats: int) -> dict:
    """Compile `part` as a program over `plan`, run one chunk untimed, then `repeats`."""
    program = Program(part, plan, auto_strategies(part, plan, jax.devices()[0].platform))
    states = program.init() if host_states is None else program.to_device(host_states)
    compile_seconds = program.compile(states)
    times = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        states, _ = program.chunk(states, 0)  # chunk() returns host arrays: it waits
        times.append(time.perf_counter() - start)
    best = min(times[1:])
    print(
        f"{part.name:>16}: compile {compile_seconds:5.1f} s, best {best:6.2f} s "
        f"({', '.join(f'{t:.2f}' for t in times[1:])})",
        flush=True,
    )
    return {
        "part": part.name,
        "compile_seconds": compile_seconds,
        "seconds": best,
        "run_seconds": times[1:],
        "strategies": program.strategies,
    }


def benchmark(args, cfg: grid_world.Config) -> dict:
    host_states = None if args.smoke else runs.final_states(args.run, cfg.sweep)
    # One evaluation per chunk.
    cfg = dataclasses.replace(
        cfg, sweep=dataclasses.replace(cfg.sweep, chunk_passes=cfg.sweep.eval_every)
    )
    plan = grid_world.make_plan(cfg)
    parts = [time_part(part, plan, host_states, args.repeats) for part in PARTS]
    block = parts[-1]["seconds"]
    for part in parts:
        part["fraction_of_block"] = part["seconds"] / block
    return {
        "benchmark": "evaluation",
        "method": __doc__.split("\n\n", 2)[2].strip(),
        "settings": {
            "smoke": args.smoke,
            "run": None if args.smoke else str(args.run),
            "repeats": args.repeats,
            "experiments": sum(g.size for g in plan.groups),
            "groups": [g.name for g in plan.groups],
            "eval_every": cfg.sweep.eval_every,
            **{
                k: getattr(cfg.eval, k)
                for k in (
                    "test_logs",
                    "overlapping_logs",
                    "different_logs",
                    "control_attempts",
                    "control_max_steps",
                )
            },
        },
        "parts": parts,
    }


def to_markdown(result: dict, info: dict, command: str) -> str:
    s = result["settings"]
    rows = [
        [p["part"], p["compile_seconds"], p["seconds"], p["fraction_of_block"]]
        for p in result["parts"]
    ]
    strategies = ", ".join(result["parts"][-1]["strategies"])
    return "\n".join(
        [
            "# Grid-world sweep: what an evaluation costs\n",
            common.machine_markdown(info, command),
            "## Method\n",
            f"{result['method']}\n",
            "## Results\n",
            f"{s['experiments']} experiments ({', '.join(s['groups'])}; strategies {strategies}); "
            f"training {s['eval_every']} passes; evaluation on {s['test_logs']} + "
            f"{s['overlapping_logs']} + {s['different_logs']} logs and {s['control_attempts']} "
            f"control attempts of at most {s['control_max_steps']} steps. Networks: "
            f"{'untrained (smoke)' if s['smoke'] else s['run']}.\n",
            common.markdown_table(
                ["part", "compile s", "seconds (best)", "fraction of block"], rows
            ),
        ]
    )


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="seconds: untrained toy networks (temporary folder unless --out)",
    )
    parser.add_argument(
        "--run",
        type=Path,
        default=DEFAULT_RUN,
        help="finished grid-world run whose networks to evaluate (default results/grid_world)",
    )
    parser.add_argument("--out", type=Path, help="output folder (default results/benchmarks)")
    parser.add_argument(
        "--repeats", type=common.positive_int, help="timed runs (default 3; smoke 1)"
    )
    parser.add_argument(
        "--name", default="evaluation", help="base name of the output files (default evaluation)"
    )
    args = parser.parse_args(argv)
    common.fill_defaults(args, {"repeats": 1 if args.smoke else 3})
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = smoke_config() if args.smoke else grid_world.check_finished_run(args.run)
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
