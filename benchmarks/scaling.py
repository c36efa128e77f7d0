"""How the cost of faithful training grows with the number of experiments (seeds), the log
length, the hidden size and the device count (1 or 2 CPU devices).

    python benchmarks/scaling.py            # full run -> results/benchmarks/scaling.*
    python benchmarks/scaling.py --quick    # seconds, into a temporary folder

One timed program per point: `jax.jit` of a `lax.scan` over `--passes` passes of
`jaxloc.models.elman.train_pass`, vmapped over a batch of B independent experiments (own
`elman.init_params` key and own random log `x [T, 7]` uniform in [0, 1] each, `length = T`
passed per experiment and one trip count `steps = T - 1` for the batch as in the
grid-world sweep, horizon `--horizon` (default 10), lr 1e-3, momentum 0.5). With 2 devices
the batch is split over them with `jax.shard_map` (B/2 experiments vmapped on each
device). Every program is compiled ahead of time (`.lower().compile()`, compile seconds
reported separately) and run once untimed; then all are timed in turns, `--repeats` rounds
of one run each, so that a slow spell of the machine falls on all points alike; the best
run counts. Cost is reported as seconds per pass (of all B experiments) and microseconds
per experiment-step = time / (B * passes * (T - 1)). The batch, length and hidden sweeps
run in one process that has 2 CPU devices but place everything on the first; the device
sweep runs 1 and 2 devices each in a subprocess of this script (the device count must be
set before JAX starts), also in turns: each round runs the 1-device and the 2-device
process once, each compiling its program and timing one run. "Ratio to linear" of a point
x is t(x) / (x / x0 * t(x0)) with x0 the sweep's first point and t the time per pass:
1 = exactly linear, below 1 = better than linear (fixed costs amortised), above 1 = worse. The
"bend" of a sweep is the first point whose ratio to linear is more than 20 % above the
lowest ratio seen before it (for the batch and length sweeps that is the same as the cost
per experiment-step rising 20 % above the best so far). Two-device efficiency =
t(1 device) / (2 * t(2 devices)).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import common  # before jax: it forces the CPU device count

N_IN, LR, MOMENTUM = 7, 1e-3, 0.5
BEND_THRESHOLD = 0.2
SWEEPS = ("batch", "length", "hidden", "devices")

DEFAULTS = {
    "batches": (1, 2, 4, 8, 16, 32, 64),
    "lengths": (40, 80, 160, 320),
    "hiddens": (10, 20, 40, 80, 160),
    "base_batch": 16,
    "base_length": 160,
    "base_hidden": 40,
    "device_batch": 32,
    "horizon": 10,
    "passes": 20,
    "repeats": 3,
}
QUICK = {
    "batches": (1, 4),
    "lengths": (20, 40),
    "hiddens": (10, 20),
    "base_batch": 4,
    "base_length": 40,
    "base_hidden": 10,
    "device_batch": 4,
    "horizon": 2,
    "passes": 2,
    "repeats": 2,
}


def prepare_point(batch: int, length: int, hidden: int, horizon: int, passes: int, devices) -> dict:
    """Build, compile ahead of time and run once untimed one program; returns it with its
    arguments and the times so far."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding

    from jaxloc.models import elman

    if batch % len(devices):
        raise ValueError(f"batch {batch} does not split over {len(devices)} devices")
    key_params, key_logs = jax.random.split(jax.random.key(0))
    keys = jax.random.split(key_params, batch)
    params = jax.vmap(lambda k: elman.init_params(k, N_IN, hidden, horizon))(keys)
    velocity = elman.zeros_like(params)
    x = jax.random.uniform(key_logs, (batch, length, N_IN), jnp.float32)
    lengths = jnp.full((batch,), length, jnp.int32)

    def one_experiment(params, velocity, x, length):
        # One trip count for the batch, as the grid-world sweep runs (`train_pass(steps=)`).
        return elman.train_passes(
            params,
            velocity,
            x[None],
            length[None],
            passes,
            lr=LR,
            momentum=MOMENTUM,
            steps=x.shape[0] - 1,
        )

    program = jax.vmap(one_experiment)
    if len(devices) > 1:
        mesh = Mesh(np.array(devices), ("batch",))
        spec = PartitionSpec("batch")
        program = jax.shard_map(program, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
        sharding = NamedSharding(mesh, spec)
    else:
        sharding = SingleDeviceSharding(devices[0])
    args = jax.block_until_ready(jax.device_put((params, velocity, x, lengths), sharding))

    compiled, compile_seconds = common.compile_ahead(program, args)
    first_run, _, out = common.time_runs(compiled, args, 0)
    losses = np.asarray(out[2])
    if not np.all(np.isfinite(losses)):
        raise FloatingPointError(
            f"non-finite loss at batch {batch} length {length} "
            f"hidden {hidden} devices {len(devices)}"
        )
    return {
        "compiled": compiled,
        "args": args,
        "times": [],
        "point": {
            "batch": batch,
            "length": length,
            "hidden": hidden,
            "devices": len(devices),
            "passes": passes,
            "compile_seconds": compile_seconds,
            "first_run_seconds": first_run,
            "final_pass_mean_loss": float(losses[:, -1].mean()),
        },
    }


def time_once(prepared: dict) -> None:
    """One timed run of a prepared program, waited for."""
    import jax

    start = time.perf_counter()
    jax.block_until_ready(prepared["compiled"](*prepared["args"]))
    prepared["times"].append(time.perf_counter() - start)


def point_result(prepared: dict) -> dict:
    """The point's JSON: its timed runs and, from the best, its costs."""
    point, best = dict(prepared["point"]), min(prepared["times"])
    steps = point["batch"] * point["passes"] * (point["length"] - 1)
    point.update(
        run_seconds=prepared["times"],
        seconds_per_pass=best / point["passes"],
        us_per_experiment_step=1e6 * best / steps,
    )
    return point


def time_in_turns(shapes, horizon: int, passes: int, repeats: int, devices) -> dict[tuple, dict]:
    """Every program first built and compiled, then `repeats` rounds of one timed run each,
    so that a slow spell of the machine falls on all the points alike."""
    prepared = {shape: prepare_point(*shape, horizon, passes, devices) for shape in shapes}
    for _ in range(repeats):
        for entry in prepared.values():
            time_once(entry)
    return {shape: point_result(entry) for shape, entry in prepared.items()}


def scaling_analysis(points: list[dict], axis: str, size) -> dict:
    """Ratio to linear scaling from the first point, and the computed bend.

    `size(point)` is the quantity cost should be linear in (B, T - 1, or hidden).
    """
    x0, t0 = size(points[0]), points[0]["seconds_per_pass"]
    lowest, bend = math.inf, None
    for i, point in enumerate(points):
        ratio = point["seconds_per_pass"] / (size(point) / x0 * t0)
        point["ratio_to_linear"] = ratio
        if i > 0:
            prev = points[i - 1]
            point["local_exponent"] = math.log(
                point["seconds_per_pass"] / prev["seconds_per_pass"]
            ) / math.log(size(point) / size(prev))
        if bend is None and ratio > (1 + BEND_THRESHOLD) * lowest:
            bend = point
        lowest = min(lowest, ratio)
    best = min(points, key=lambda p: p["us_per_experiment_step"])
    if bend is None:
        note = (
            f"no bend: the ratio to linear never rises more than "
            f"{BEND_THRESHOLD:.0%} above its lowest so far (last point "
            f"{points[-1]['ratio_to_linear']:.2f} x linear)"
        )
    else:
        prior = min(p["ratio_to_linear"] for p in points[: points.index(bend)])
        note = (
            f"bends at {axis} = {bend[axis]}: {bend['ratio_to_linear']:.2f} x linear, "
            f"{bend['ratio_to_linear'] / prior - 1:.0%} above the lowest ratio before it "
            f"({prior:.2f}); {bend['us_per_experiment_step']:.3g} us per experiment-step"
        )
    note += (
        f"; cheapest per experiment-step at {axis} = {best[axis]} "
        f"({best['us_per_experiment_step']:.3g} us)"
    )
    return {
        "axis": axis,
        "points": points,
        "bend_at": None if bend is None else bend[axis],
        "bend_note": note,
    }


def device_points(args) -> list[dict]:
    """The device sweep: `--only devices --devices N` in a subprocess for N = 1 and 2, in
    turns for `--repeats` rounds (one timed run each); the best run of each counts, and
    the compile and first-run seconds are the first round's."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(common.REPO), env.get("PYTHONPATH")) if p)
    rounds = {1: [], 2: []}
    for _ in range(args.repeats):
        for count, points in rounds.items():
            cmd = [
                sys.executable,
                str(Path(__file__).resolve()),
                "--only",
                "devices",
                "--devices",
                str(count),
                "--device-batch",
                str(args.device_batch),
                "--base-length",
                str(args.base_length),
                "--base-hidden",
                str(args.base_hidden),
                "--horizon",
                str(args.horizon),
                "--passes",
                str(args.passes),
                "--repeats",
                "1",
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
            if proc.returncode != 0:
                raise RuntimeError(
                    f"device subprocess {count} failed:\n{proc.stdout}\n{proc.stderr}"
                )
            points.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    result = []
    for points in rounds.values():
        times = [t for p in points for t in p["run_seconds"]]
        result.append(point_result({"point": points[0], "times": times}))
        report(result[-1])
    return result


def report(point: dict) -> None:
    print(
        f"B {point['batch']:>3} T {point['length']:>3} H {point['hidden']:>3} "
        f"{point['devices']}d: {point['us_per_experiment_step']:8.3f} us/exp-step, "
        f"{point['seconds_per_pass'] * 1e3:8.2f} ms/pass, compile "
        f"{point['compile_seconds']:.2f} s",
        flush=True,
    )


def benchmark(args) -> dict:
    import jax

    shapes = {
        "batch": [(b, args.base_length, args.base_hidden) for b in args.batches],
        "length": [(args.base_batch, t, args.base_hidden) for t in args.lengths],
        "hidden": [(args.base_batch, args.base_length, h) for h in args.hiddens],
    }
    # A shape in more than one sweep is one program, timed once per round.
    unique = list(dict.fromkeys(shape for sweep in shapes.values() for shape in sweep))
    measured = time_in_turns(unique, args.horizon, args.passes, args.repeats, jax.devices()[:1])
    for shape in unique:
        report(measured[shape])
    sizes = {
        "batch": lambda p: p["batch"],
        "length": lambda p: p["length"] - 1,
        "hidden": lambda p: p["hidden"],
    }
    sweeps = {
        name: scaling_analysis([dict(measured[shape]) for shape in sweep], name, sizes[name])
        for name, sweep in shapes.items()
    }
    one, two = device_points(args)
    efficiency = one["seconds_per_pass"] / (2 * two["seconds_per_pass"])
    sweeps["devices"] = {
        "axis": "devices",
        "points": [one, two],
        "two_device_efficiency": efficiency,
        "two_device_speedup": one["seconds_per_pass"] / two["seconds_per_pass"],
        "final_loss_abs_difference": abs(one["final_pass_mean_loss"] - two["final_pass_mean_loss"]),
        "bend_note": (
            f"2 devices run {one['seconds_per_pass'] / two['seconds_per_pass']:.2f}"
            f" x as fast as 1 (efficiency {efficiency:.2f}; "
            + (
                "scales"
                if efficiency >= 1 - BEND_THRESHOLD
                else f"bends: more than {BEND_THRESHOLD:.0%} below linear"
            )
            + ")"
        ),
    }
    return {
        "benchmark": "scaling",
        "method": " ".join(__doc__.split("\n\n", 2)[2].split()),
        "settings": {
            "smoke": args.smoke,
            "quick": args.smoke,
            "batches": list(args.batches),
            "lengths": list(args.lengths),
            "hiddens": list(args.hiddens),
            "base_batch": args.base_batch,
            "base_length": args.base_length,
            "base_hidden": args.base_hidden,
            "device_batch": args.device_batch,
            "passes": args.passes,
            "repeats": args.repeats,
            "n_in": N_IN,
            "horizon": args.horizon,
            "lr": LR,
            "momentum": MOMENTUM,
            "bend_threshold": BEND_THRESHOLD,
            "devices_used": "batch/length/hidden sweeps: 1 device (cpu:0) of 2 available; "
            "devices sweep: 1 and 2 devices, each in its own process",
        },
        "sweeps": sweeps,
    }


def to_markdown(result: dict, info: dict, command: str) -> str:
    s, sweeps = result["settings"], result["sweeps"]

    def sweep_table(name: str, axis_label: str) -> str:
        rows = [
            [
                p[name],
                p["seconds_per_pass"] * 1e3,
                p["us_per_experiment_step"],
                p["ratio_to_linear"],
                p.get("local_exponent", "-"),
                p["compile_seconds"],
            ]
            for p in sweeps[name]["points"]
        ]
        return common.markdown_table(
            [
                axis_label,
                "ms / pass",
                "us / exp-step",
                "ratio to linear",
                "local exponent",
                "compile s",
            ],
            rows,
        )

    dev = sweeps["devices"]
    dev_rows = [
        [
            p["devices"],
            p["seconds_per_pass"] * 1e3,
            p["us_per_experiment_step"],
            p["compile_seconds"],
            p["final_pass_mean_loss"],
        ]
        for p in dev["points"]
    ]
    return "\n".join(
        [
            "# Scaling of faithful training: experiments, log length, hidden size, devices\n",
            common.machine_markdown(info, command),
            f"Method: {result['method']}\n",
            f"{s['passes']} passes per timed run, best of {s['repeats']} runs; horizon "
            f"{s['horizon']}, {s['n_in']} inputs. {s['devices_used']}.\n",
            f"## Batch B (experiments), T = {s['base_length']}, hidden {s['base_hidden']}, "
            "1 device\n",
            sweep_table("batch", "B"),
            f"Bend: {sweeps['batch']['bend_note']}.\n",
            f"## Log length T, B = {s['base_batch']}, hidden {s['base_hidden']}, 1 device "
            "(linear in T - 1 steps)\n",
            sweep_table("length", "T"),
            f"Bend: {sweeps['length']['bend_note']}.\n",
            f"## Hidden size, B = {s['base_batch']}, T = {s['base_length']}, 1 device "
            "(ratio to linear in hidden)\n",
            sweep_table("hidden", "hidden"),
            f"Bend: {sweeps['hidden']['bend_note']}.\n",
            f"## Devices, B = {s['device_batch']}, T = {s['base_length']}, hidden "
            f"{s['base_hidden']} (one process per device count)\n",
            common.markdown_table(
                ["devices", "ms / pass", "us / exp-step", "compile s", "final-pass mean loss"],
                dev_rows,
            ),
            f"Two-device efficiency t1 / (2 t2) = {dev['two_device_efficiency']:.3g} "
            f"(speed-up {dev['two_device_speedup']:.3g}); |loss difference| "
            f"{dev['final_loss_abs_difference']:.2g}. {dev['bend_note']}.\n",
        ]
    )


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick",
        "--smoke",
        dest="smoke",
        action="store_true",
        help="seconds: two points per sweep, tiny shapes (writes to a "
        "temporary folder unless --out)",
    )
    parser.add_argument("--out", type=Path, help="output folder (default results/benchmarks)")
    parser.add_argument("--batches", type=common.positive_ints)
    parser.add_argument("--lengths", type=common.positive_ints)
    parser.add_argument("--hiddens", type=common.positive_ints)
    for name in (
        "base_batch",
        "base_length",
        "base_hidden",
        "device_batch",
        "horizon",
        "passes",
        "repeats",
    ):
        parser.add_argument("--" + name.replace("_", "-"), type=common.positive_int)
    parser.add_argument("--only", choices=["devices"], help=argparse.SUPPRESS)
    parser.add_argument("--devices", type=int, choices=[1, 2], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    common.fill_defaults(args, QUICK if args.smoke else DEFAULTS)
    if min((*args.lengths, args.base_length)) < 2:
        parser.error("log lengths must be at least 2")
    if args.device_batch % 2:
        parser.error("--device-batch must be even (it is split over 2 devices)")
    if (args.only is None) != (args.devices is None):
        parser.error("--only devices and --devices go together")
    return args


def device_main(args) -> int:
    """Hidden mode: one device-sweep point on `--devices` devices, printed as JSON."""
    common.force_cpu_devices(args.devices)
    import jax

    devices = jax.devices()
    assert len(devices) == args.devices, devices
    shape = (args.device_batch, args.base_length, args.base_hidden)
    point = time_in_turns([shape], args.horizon, args.passes, args.repeats, devices)[shape]
    point["device_list"] = [str(d) for d in devices]
    print(json.dumps(point))
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.only == "devices":
        return device_main(args)
    common.force_cpu_devices(2)
    return common.run_and_write(
        "scaling", common.output_folder(args.out, args.smoke), lambda: benchmark(args), to_markdown
    )


if __name__ == "__main__":
    sys.exit(main())
