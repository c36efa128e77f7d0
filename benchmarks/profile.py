"""What bounds a faithful training step on this CPU: the memory traffic and work of one
experiment-step, what the compiled step loop does, and the achieved rates against this
machine's own rates measured in the same run.

    python benchmarks/profile.py           # grid 80x10, sonar 20x80, 80x80 -> results/benchmarks/
    python benchmarks/profile.py --smoke   # seconds, into a temporary folder

Per shape (n_in, hidden, horizon, log length T), batch k (experiments vmapped at once on
one device: 1, the `auto` chunk, and the whole group) and trip count:

* *trip count*: `per-experiment`: `elman.train_pass` loops `length - 1` steps, each
  experiment its own (batched under vmap); `shared`: one bound for the batch
  (`train_pass(steps=)`, what the grid-world sweep passes). The logs all have length T,
  so both do the same work.
* *traffic*: the faithful rule updates every weight at every step, so a step must read
  and write all of them: 12 bytes per parameter (read the current and previous weights,
  write the new ones: `elman.heavy_ball_update`). This is a lower bound on the bytes a
  step moves.
* *flops*: XLA's cost analysis of the compiled single step (forward, hand-written
  backward, update) of one experiment.
* From the compiled training program (the XLA HLO after optimisation): in the body of
  the step loop, per step (the body runs `elman.LOOP_STEPS` steps), the *kernels*
  (instructions that launch work: fusions, dots, copies, conditionals; not parameters,
  tuples, constants or bitcasts) and the *copies* with the bytes they move (read and
  write) per experiment.
* *time*: `jax.jit` of `elman.train_passes` vmapped over k experiments with own random
  logs `x [T, n_in]` uniform in [0, 1], compiled ahead of time, run once untimed, best of
  `--repeats`; microseconds per experiment-step = time / (k * passes * (T - 1)).

The machine's rates, measured with the same JAX on one device: *stream*: a jitted
`fori_loop` of the same momentum update over float32 arrays of the batch's state size
(params + velocity of k experiments; 16 bytes per parameter per iteration), the best rate
this machine moves that working set at; *per-kernel*: the step time of a 1-1-1 network
(negligible work) at batch 1 divided by its loop body's kernels; *matmul*: GFLOP/s of a
512 x 512 float32 matmul. From these the report gives, per point, the time the traffic
alone would take at the stream rate and the time the kernels alone would take at the
per-kernel cost, as fractions of the measured step.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import common  # before jax: it forces the CPU device count

common.force_cpu_devices(1)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxloc.models import elman  # noqa: E402
from jaxloc.runtime.program import CPU_CACHE_BUDGET  # noqa: E402

LR, MOMENTUM = 1e-3, 0.5
# (name, n_in, hidden, horizon, log length, group size): the grid world's largest group
# and the sonar's 80-step groups on its training drive, with 14 inputs, where the sonar's
# networks have 16 (8-unit code + 8 motor values): kept so that runs compare over time.
SHAPES = (
    ("grid 80x10", 7, 80, 10, 158, 90),
    ("sonar 20x80", 14, 20, 80, 465, 10),
    ("sonar 80x80", 14, 80, 80, 465, 10),
)
SMOKE_SHAPES = (("tiny 8x2", 3, 8, 2, 20, 4),)
TRIP_COUNTS = ("per-experiment", "shared")
NOT_KERNELS = {"parameter", "tuple", "get-tuple-element", "constant", "bitcast"}
DTYPE_BYTES = {"f32": 4, "s32": 4, "pred": 1}


def best_seconds(fn, args, repeats: int) -> float:
    return min(common.time_runs(fn, args, repeats)[1])


def step_flops(n_in: int, hidden: int, horizon: int) -> float:
    """XLA's flop count of one compiled faithful step of one experiment."""

    def one_step(params, velocity, x_t, h_prev, target, mask):
        grads, hidden, _ = elman.step_gradient(
            params, x_t, h_prev, target, mask, jnp.ones_like(params["b_hidden"])
        )
        velocity = jax.tree.map(lambda v, g: MOMENTUM * v - LR * g, velocity, grads)
        return jax.tree.map(jnp.add, params, velocity), velocity, hidden

    params = elman.init_params(jax.random.key(0), n_in, hidden, horizon)
    args = (
        params,
        elman.zeros_like(params),
        jnp.zeros(n_in),
        jnp.zeros(hidden),
        jnp.zeros((horizon, n_in)),
        jnp.ones(horizon),
    )
    analysis = jax.jit(one_step).lower(*args).compile().cost_analysis()
    analysis = analysis[0] if isinstance(analysis, list) else analysis
    return float(analysis["flops"])


def step_loop_body(hlo: str) -> list[tuple[str, str]]:
    """`(op, result type)` of every instruction in the step loop's body: the body of a
    `while` that contains no other loop, the largest if several."""
    computations = {}
    for block in re.findall(r"\n((?:ENTRY )?%[\w.\-]+ .*?\{\n.*?\n\})", hlo, re.S):
        name = re.match(r"(?:ENTRY )?%([\w.\-]+)", block).group(1)
        computations[name] = block
    bodies = [computations[b] for b in re.findall(r"while\(.*?body=%([\w.\-]+)", hlo)]
    innermost = max((b for b in bodies if " while(" not in b), key=len)
    return re.findall(r"=\s*(\S+)\s+([a-z\-]+)\(", innermost)


def type_bytes(hlo_type: str) -> int:
    """Bytes of an HLO array type such as `f32[4,80,70]{2,1,0}`."""
    dtype, dims = re.match(r"(\w+)\[([\d,]*)\]", hlo_type).groups()
    return DTYPE_BYTES.get(dtype, 4) * int(np.prod([int(d) for d in dims.split(",") if d]))


def train_program(n_in, hidden, horizon, length, batch, passes, trip_count):
    """Compiled `passes` passes of `batch` experiments vmapped on one device, and its
    arguments."""
    key_p, key_x = jax.random.split(jax.random.key(1))
    params = jax.vmap(lambda k: elman.init_params(k, n_in, hidden, horizon))(
        jax.random.split(key_p, batch)
    )
    x = jax.random.uniform(key_x, (batch, 1, length, n_in))
    lengths = jnp.full((batch, 1), length, jnp.int32)
    steps = length - 1 if trip_count == "shared" else None

    def run(params, velocity, x, lengths):
        return jax.vmap(
            lambda p, v, xs, ls: elman.train_passes(
                p, v, xs, ls, passes, lr=LR, momentum=MOMENTUM, steps=steps
            )
        )(params, velocity, x, lengths)

    args = (params, elman.zeros_like(params), x, lengths)
    return common.compile_ahead(run, args)[0], args


def stream_rate(n_floats: int, repeats: int) -> float:
    """Bytes per second of `v = m v - lr g; w = w + v` over `n_floats` weights
    (16 bytes per weight per iteration), iterated in a jitted loop."""
    iterations = max(10, int(2e8 // (16 * n_floats)))
    w, v = jnp.zeros(n_floats), jnp.zeros(n_floats)

    @jax.jit
    def run(w, v):
        def body(_, carry):
            w, v = carry
            v = MOMENTUM * v - LR * (w * 1e-3)
            return w + v, v

        return jax.lax.fori_loop(0, iterations, body, (w, v))

    return 16 * n_floats * iterations / best_seconds(run, (w, v), repeats)


def matmul_flops_rate(repeats: int) -> float:
    a = jnp.ones((512, 512))
    matmul = jax.jit(lambda a: a @ a)
    return 2 * 512**3 / best_seconds(matmul, (a,), repeats)


def measure(n_in, hidden, horizon, length, batch, passes, trip_count, repeats) -> dict:
    """Time one training program and read its step loop from the compiled HLO."""
    compiled, args = train_program(n_in, hidden, horizon, length, batch, passes, trip_count)
    seconds = best_seconds(compiled, args, repeats)
    body = step_loop_body(compiled.as_text())
    copies = [hlo_type for hlo_type, op in body if op == "copy"]
    per_step = 1 / elman.LOOP_STEPS
    return {
        "us_per_step": 1e6 * seconds / (batch * passes * (length - 1)),
        "kernels_per_step": per_step * sum(op not in NOT_KERNELS for _, op in body),
        "copies_per_step": per_step * len(copies),
        "copy_bytes_per_step": per_step * 2 * sum(type_bytes(t) for t in copies) / batch,
    }


def benchmark(args) -> dict:
    tiny = measure(1, 1, 1, 200, 1, args.passes, "per-experiment", args.repeats)
    per_kernel_us = tiny["us_per_step"] / tiny["kernels_per_step"]
    machine = {
        "per_kernel_us": per_kernel_us,
        "matmul_gflops": matmul_flops_rate(args.repeats) / 1e9,
    }
    rows = []
    for name, n_in, hidden, horizon, length, group in args.shapes:
        n_output = (hidden + 1) * horizon * n_in
        n_params = n_in * hidden + hidden * hidden + hidden + n_output
        state_bytes, traffic = 8 * n_params, 12 * n_params
        fits = max(1, CPU_CACHE_BUDGET // state_bytes)
        auto_k = max(d for d in range(1, min(group, fits) + 1) if group % d == 0)
        flops = step_flops(n_in, hidden, horizon)
        for batch in sorted({1, auto_k, group}):
            stream = stream_rate(batch * n_params, args.repeats)
            for trip_count in TRIP_COUNTS:
                point = measure(
                    n_in, hidden, horizon, length, batch, args.passes, trip_count, args.repeats
                )
                step_s = 1e-6 * point["us_per_step"]
                rows.append(
                    {
                        "shape": name,
                        "n_in": n_in,
                        "hidden": hidden,
                        "horizon": horizon,
                        "log_length": length,
                        "batch": batch,
                        "auto_batch": auto_k,
                        "trip_count": trip_count,
                        "parameters": n_params,
                        "working_set_kib": batch * state_bytes / 1024,
                        "traffic_bytes_per_step": traffic,
                        "flops_per_step": flops,
                        **point,
                        "achieved_gb_s": traffic / step_s / 1e9,
                        "stream_gb_s": stream / 1e9,
                        "traffic_share": traffic / stream / step_s,
                        "achieved_gflops": flops / step_s / 1e9,
                        "kernel_share": point["kernels_per_step"]
                        * per_kernel_us
                        / (batch * point["us_per_step"]),
                    }
                )
                print(
                    f"{name:>12} batch {batch:>3} {trip_count:>14}: "
                    f"{point['us_per_step']:8.3f} us/step, {point['copies_per_step']} copies, "
                    f"{traffic / step_s / 1e9:5.1f} GB/s of {stream / 1e9:5.1f} stream",
                    flush=True,
                )
    return {
        "benchmark": "profile",
        "method": " ".join(__doc__.split("\n\n", 2)[2].split()),
        "settings": {"smoke": args.smoke, "passes": args.passes, "repeats": args.repeats},
        "machine_rates": machine,
        "results": rows,
    }


def to_markdown(result: dict, info: dict, command: str) -> str:
    m = result["machine_rates"]
    headers = [
        "shape",
        "batch",
        "trip count",
        "working set KiB",
        "us/step",
        "traffic KiB/step",
        "copies/step",
        "copied KiB/step",
        "achieved GB/s",
        "stream GB/s",
        "traffic share",
        "MFLOP/step",
        "GFLOP/s",
        "kernels/step",
        "kernel share",
    ]
    rows = [
        [
            r["shape"],
            r["batch"] if r["batch"] != r["auto_batch"] else f"{r['batch']} (auto)",
            r["trip_count"],
            r["working_set_kib"],
            r["us_per_step"],
            r["traffic_bytes_per_step"] / 1024,
            r["copies_per_step"],
            r["copy_bytes_per_step"] / 1024,
            r["achieved_gb_s"],
            r["stream_gb_s"],
            r["traffic_share"],
            r["flops_per_step"] / 1e6,
            r["achieved_gflops"],
            r["kernels_per_step"],
            r["kernel_share"],
        ]
        for r in result["results"]
    ]
    return "\n".join(
        [
            "# Profile: what bounds a faithful training step\n",
            common.machine_markdown(info, command),
            f"Method: {result['method']}\n",
            f"Machine rates (one device): per kernel {m['per_kernel_us']:.3f} us; "
            f"512 x 512 matmul {m['matmul_gflops']:.1f} GFLOP/s.\n",
            common.markdown_table(headers, rows),
            "*traffic share* = (traffic / stream rate) / measured step: the part of a step that "
            "moving its weights at this machine's best rate for that working set explains. "
            "*kernel share* = kernels x per-kernel cost / (batch x step): the part that the fixed "
            "cost of the step's kernels explains.\n",
        ]
    )


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="seconds: one tiny shape (writes to a temporary folder unless --out)",
    )
    parser.add_argument("--out", type=Path, help="output folder (default results/benchmarks)")
    parser.add_argument(
        "--passes", type=common.positive_int, help="passes per timed run (default 3; smoke 1)"
    )
    parser.add_argument(
        "--repeats", type=common.positive_int, help="timed runs (default 3; smoke 1)"
    )
    args = parser.parse_args(argv)
    args.shapes = SMOKE_SHAPES if args.smoke else SHAPES
    common.fill_defaults(
        args, {"passes": 1, "repeats": 1} if args.smoke else {"passes": 3, "repeats": 3}
    )
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    return common.run_and_write(
        "profile", common.output_folder(args.out, args.smoke), lambda: benchmark(args), to_markdown
    )


if __name__ == "__main__":
    sys.exit(main())
