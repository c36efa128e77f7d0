"""Two processes against one: throughput of the paper grid-world program run by 1 process
with 2 CPU devices and by 2 processes with 1 device each, the overhead taken apart.

    python benchmarks/processes.py            # -> results/benchmarks/processes.{json,md}
    python benchmarks/processes.py --smoke    # seconds, into a temporary folder

Each setup executes the program of the paper sweep file (`jaxloc/sweeps/grid_world.toml`:
all 18 configurations x `--seeds` seeds, 30 as in the paper, `--passes` passes in chunks
of `--chunk-passes`, the strategies `auto` picks for two devices) chunk by chunk as
`python -m jaxloc.sweep` does:

* 1x2: one process, two CPU devices;
* 2x1: two processes on this machine, one CPU device each, joined by `jax.distributed`
  (gloo collectives over local TCP), as `--coordinator ... --num-processes 2` runs them;
* 2x1 pinned: the same, each process held to one core of its own (`sched_setaffinity`),
  as each process of a cluster has its machine's cores to itself.

They take turns, `--repeats` rounds. Every process times each chunk's steps:

* compute: the compiled chunk program, waited for;
* metrics: gathering the chunk's metrics to every process (`Program.host_metrics`);
* states: gathering the states that process 0 checkpoints (`Program.to_host`);
* save: process 0's orbax checkpoint of them (the other process goes on, and waits for
  process 0 at the next gather).

The first chunk (warm-up) is left out; `t` is a round's mean wall time per chunk on
process 0, the best round counts. Throughput is experiments x chunk passes / `t`, the
efficiency `t_1x2 / t_2x1`, and the overhead `t_2x1 - t_1x2` is the sum of the steps'
differences. A gather's time includes waiting for the other process to arrive; the
smaller of the two processes' times is the exchange itself. The bytes exchanged per chunk
are the gathered metrics and states (their host size): in a run of N processes each one
receives (N - 1) / N of them once per chunk, whatever N, while each process's share of
the compute shrinks as 1 / N. All runs must compute the same metrics bit for bit
(checked with a hash of every chunk's metrics).

Extrapolation to N machines like this one on a 1 Gbit/s network, for the paper's chunks
of 500 passes: a chunk takes `C / N + S + X(N)`, with `C` the 1x2 compute per chunk
(scaled to 500 passes), `S` process 0's checkpoint save (which every process waits for)
and `X(N) = (N - 1) / N * bytes / bandwidth` the exchange; the efficiency is
`(C + S) / (N (C / N + S + X(N)))`. It leaves out latency and the network's contention.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common
import numpy as np

if sys.argv[1:2] != ["--worker"]:  # a worker keeps the device count its setup gave it
    common.force_cpu_devices(2)

SWEEP_FILE = common.REPO / "jaxloc" / "sweeps" / "grid_world.toml"
# processes, devices per process, whether each process is held to a core of its own
SETUPS = {"1x2": (1, 2, False), "2x1": (2, 1, False), "2x1 pinned": (2, 1, True)}
TWO_PROCESS_SETUPS = ("2x1", "2x1 pinned")
STEPS = ("compute", "metrics", "states", "save")
PAPER_CHUNK_PASSES = 500  # grid_world.toml's chunk_passes
NETWORK_BYTES_PER_SECOND = 1e9 / 8  # 1 Gbit/s Ethernet, for the extrapolation
MACHINES = (2, 4, 8, 16, 32)


def sweep_text(args) -> str:
    """The paper sweep file with the benchmark's seeds and passes (its [sweep] table's
    values replaced; the [quick] profile after it stays)."""
    text = SWEEP_FILE.read_text()
    paper, quick = text.split("\n[quick", 1)
    for old, new in (
        ("seeds = 30", f"seeds = {args.seeds}"),
        ("passes = 20000", f"passes = {args.passes}"),
        ("chunk_passes = 500", f"chunk_passes = {args.chunk_passes}"),
    ):
        assert paper.count(old) == 1, old
        paper = paper.replace(old, new)
    return paper + "\n[quick" + quick


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_setup(name: str, sweep_file: Path, folder: Path) -> list[dict]:
    """One run of setup `name`: its processes started together; their reports."""
    n_processes, n_devices, pinned = SETUPS[name]
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n_devices}"}
    cluster = ["--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2"]
    processes = []
    for i in range(n_processes):
        report = folder / f"{i}.json"
        command = [sys.executable, __file__, "--worker", str(sweep_file), str(report), str(i)]
        command += ["--pin"] if pinned else []
        if n_processes > 1:
            command += [*cluster, "--process-id", str(i)]
        processes.append(subprocess.Popen(command, env=env))
    for p in processes:
        if p.wait(timeout=3600) != 0:
            raise RuntimeError(f"a {name} process failed (exit code {p.returncode})")
    reports = [json.loads((folder / f"{i}.json").read_text()) for i in range(n_processes)]
    counts = [len(r["devices"]) for r in reports]
    if counts != [n_devices] * n_processes:
        raise RuntimeError(f"the {name} processes had {counts} devices, not {n_devices} each")
    if pinned and [r["cores"] for r in reports] != [[i] for i in range(n_processes)]:
        raise RuntimeError(f"the {name} processes were not held to a core each")
    return reports


def worker(argv) -> None:
    """One process of a run: `SWEEP_FILE REPORT CORE [--pin] [cluster options]`; writes
    REPORT (JSON) and its checkpoints beside it. `--pin` holds it to core CORE."""
    sweep_file, report, core, rest = Path(argv[0]), Path(argv[1]), int(argv[2]), argv[3:]
    if rest[:1] == ["--pin"]:
        # Before JAX starts: XLA sizes its thread pool by the cores a process may use.
        os.sched_setaffinity(0, {core})
        rest = rest[1:]
    from jaxloc.runtime import distributed

    distributed.start(distributed.parse_known(rest))  # before JAX's backends start
    import jax
    import numpy as np

    from jaxloc.experiments import EXPERIMENTS
    from jaxloc.runtime import config as config_lib
    from jaxloc.runtime.checkpoints import Checkpoints
    from jaxloc.runtime.program import Program, auto_strategies

    experiment = EXPERIMENTS["grid_world"]
    cfg = config_lib.load(sweep_file, experiment.Config)
    plan = experiment.make_plan(cfg)
    program = Program(experiment, plan, auto_strategies(experiment, plan, "cpu"))
    states = program.init()
    compile_seconds = program.compile(states)
    primary = distributed.is_primary()
    checkpoints = Checkpoints(report.parent / "checkpoints") if primary else None
    per_chunk, chunks, digest = program.evals_per_chunk, [], hashlib.sha256()
    metrics = [
        np.zeros((g.size, plan.n_evals, len(plan.metric_names)), np.float32) for g in plan.groups
    ]
    for chunk in range(plan.passes // plan.chunk_passes):
        times = {"start": time.perf_counter()}
        states, values = program.advance(states, chunk * per_chunk)
        jax.block_until_ready((states, values))
        times["compute"] = time.perf_counter()
        values = program.host_metrics(values)
        times["metrics"] = time.perf_counter()
        host_states = program.to_host(states)
        times["states"] = time.perf_counter()
        for m, v in zip(metrics, values):
            m[:, chunk * per_chunk : (chunk + 1) * per_chunk] = v
            digest.update(np.ascontiguousarray(v).tobytes())
        if primary:
            tree = {"states": host_states, "metrics": metrics, "next_chunk": np.array(chunk + 1)}
            checkpoints.save(chunk + 1, tree)
        times["save"] = time.perf_counter()
        marks = ["start", *STEPS]
        chunks.append({s: times[s] - times[p] for p, s in zip(marks, marks[1:])})
    if primary:
        checkpoints.close()
        np.savez(report.parent / "metrics.npz", **{g.name: m for g, m in zip(plan.groups, metrics)})
    sizes = {
        "metrics": sum(v.nbytes for v in values),
        "states": sum(leaf.nbytes for leaf in jax.tree.leaves(host_states)),
    }
    report.write_text(
        json.dumps(
            {
                "process": distributed.index(),
                "devices": [str(d) for d in jax.local_devices()],
                "cores": sorted(os.sched_getaffinity(0)),
                "experiments": sum(program.sizes),
                "strategies": program.strategies,
                "compile_seconds": compile_seconds,
                "chunks": chunks,
                "bytes_per_chunk": sizes,
                "metrics_sha256": digest.hexdigest(),
            }
        )
    )


def summarize_round(reports: list[dict], chunk_passes: int) -> dict:
    """Mean seconds per chunk (first chunk left out) of each step, per process."""
    per_process = []
    for report in reports:
        steady = report["chunks"][1:] or report["chunks"]
        mean = {s: sum(c[s] for c in steady) / len(steady) for s in STEPS}
        per_process.append({**mean, "wall": sum(mean.values())})
    wall = per_process[0]["wall"]
    return {
        "seconds_per_chunk": per_process,
        "wall_seconds_per_chunk": wall,
        "experiment_passes_per_second": reports[0]["experiments"] * chunk_passes / wall,
        "exchange_seconds_per_chunk": min(p["metrics"] + p["states"] for p in per_process),
        "metrics_sha256": reports[0]["metrics_sha256"],
    }


def benchmark(args) -> dict:
    rounds = {name: [] for name in SETUPS}
    reports = {}
    with tempfile.TemporaryDirectory(prefix="jaxloc-processes-") as tmp:
        sweep_file = Path(tmp) / "grid_world.toml"
        sweep_file.write_text(sweep_text(args))
        for r in range(args.repeats):
            for name in SETUPS:
                folder = run_folder(Path(tmp), name, r)
                folder.mkdir()
                reports[name] = run_setup(name, sweep_file, folder)
                rounds[name].append(summarize_round(reports[name], args.chunk_passes))
                row = rounds[name][-1]
                print(
                    f"round {r} {name}: {row['wall_seconds_per_chunk']:.3f} s per chunk, "
                    f"metrics {row['metrics_sha256'][:12]}",
                    flush=True,
                )
        hashes = {row["metrics_sha256"] for rows in rounds.values() for row in rows}
        if len(hashes) != 1:
            raise RuntimeError(
                "the runs computed different metrics (their hashes are printed above): "
                + differences(Path(tmp), args.repeats - 1)
            )
    best = {
        name: min(rows, key=lambda row: row["wall_seconds_per_chunk"])
        for name, rows in rounds.items()
    }
    one = best["1x2"]
    overhead = {
        name: {
            step: best[name]["seconds_per_chunk"][0][step] - one["seconds_per_chunk"][0][step]
            for step in STEPS
        }
        for name in TWO_PROCESS_SETUPS
    }
    sizes = reports["2x1"][0]["bytes_per_chunk"]
    return {
        **extrapolate(one["seconds_per_chunk"][0], sum(sizes.values()), args.chunk_passes),
        "benchmark": "processes",
        "method": " ".join(__doc__.split("\n\n", 2)[2].split()),
        "settings": {
            "smoke": args.smoke,
            "sweep_file": str(SWEEP_FILE.relative_to(common.REPO)),
            "seeds": args.seeds,
            "passes": args.passes,
            "chunk_passes": args.chunk_passes,
            "repeats": args.repeats,
            "experiments": reports["1x2"][0]["experiments"],
            "strategies": reports["1x2"][0]["strategies"],
        },
        "compile_seconds": {name: [r["compile_seconds"] for r in reports[name]] for name in SETUPS},
        "rounds": rounds,
        "best": best,
        "efficiency": {
            name: one["wall_seconds_per_chunk"] / best[name]["wall_seconds_per_chunk"]
            for name in TWO_PROCESS_SETUPS
        },
        "overhead_seconds_per_chunk": overhead,
        "bytes_per_chunk": sizes,
        "metrics_bit_identical": True,
    }


def run_folder(tmp: Path, name: str, round_: int) -> Path:
    return tmp / f"{name.replace(' ', '_')}_{round_}"


def differences(tmp: Path, last_round: int) -> str:
    """Where the last round's 1x2 and 2x1 metrics differ: per group, the experiments
    that differ, the largest difference and the metrics it is in."""
    from jaxloc.experiments import grid_world

    names = grid_world.METRICS
    one, two = (
        np.load(run_folder(tmp, name, last_round) / "metrics.npz") for name in ("1x2", "2x1")
    )
    parts = []
    for group in one.files:
        a, b = one[group], two[group]
        differ = (a != b) & ~(np.isnan(a) & np.isnan(b))
        if differ.any():
            worst = np.nanmax(np.abs(a - b))
            metrics = sorted({names[m] for m in np.nonzero(differ.any(axis=(0, 1)))[0]})
            parts.append(
                f"{group}: {int(differ.any(axis=(1, 2)).sum())} of {len(a)} experiments, "
                f"first at evaluation {int(np.nonzero(differ.any(axis=(0, 2)))[0][0])}, "
                f"at most {worst:.3g} apart, in {', '.join(metrics)}"
            )
    return "; ".join(parts) or "no group differs in its saved metrics"


def extrapolate(one: dict, total_bytes: int, chunk_passes: int) -> dict:
    """The efficiency on N machines (`MACHINES`), as the module's docstring says."""
    compute = one["compute"] * PAPER_CHUNK_PASSES / chunk_passes
    save = one["save"]
    efficiency = {}
    for n in MACHINES:
        exchange = (n - 1) / n * total_bytes / NETWORK_BYTES_PER_SECOND
        efficiency[str(n)] = (compute + save) / (n * (compute / n + save + exchange))
    return {
        "extrapolation": {
            "paper_chunk_compute_seconds": compute,
            "save_seconds": save,
            "network_bytes_per_second": NETWORK_BYTES_PER_SECOND,
            "efficiency_on_n_machines": efficiency,
        }
    }


def to_markdown(result: dict, info: dict, command: str) -> str:
    s, best, extra = result["settings"], result["best"], result["extrapolation"]
    rows = []
    for name in SETUPS:
        for i, p in enumerate(best[name]["seconds_per_chunk"]):
            rows.append([name, i, *(1e3 * p[k] for k in (*STEPS, "wall"))])
    for name in TWO_PROCESS_SETUPS:
        rows.append(
            [
                f"{name} - 1x2",
                0,
                *(1e3 * result["overhead_seconds_per_chunk"][name][k] for k in STEPS),
                1e3
                * (best[name]["wall_seconds_per_chunk"] - best["1x2"]["wall_seconds_per_chunk"]),
            ]
        )
    throughput = ", ".join(
        f"{name} {best[name]['experiment_passes_per_second']:.0f}" for name in SETUPS
    )
    efficiency = ", ".join(f"{name} {e:.3f}" for name, e in result["efficiency"].items())
    total = sum(result["bytes_per_chunk"].values())
    exchange = best["2x1"]["exchange_seconds_per_chunk"]
    return "\n".join(
        [
            "# One process with two devices against two processes with one\n",
            common.machine_markdown(info, command),
            f"Method: {result['method']}\n",
            f"{s['experiments']} experiments ({s['sweep_file']}, {s['seeds']} seeds), "
            f"{s['passes']} passes in chunks of {s['chunk_passes']}, best of {s['repeats']} "
            f"rounds; strategies {', '.join(s['strategies'])}.\n",
            "## Milliseconds per chunk, by step and process\n",
            common.markdown_table(["setup", "process", *STEPS, "wall"], rows),
            f"Throughput: {throughput} experiment-passes per second; 2-process efficiency "
            f"{efficiency}. Metrics bit-identical in every run.\n",
            f"Exchanged per chunk: {result['bytes_per_chunk']['metrics'] / 1e6:.3f} MB of "
            f"metrics and {result['bytes_per_chunk']['states'] / 1e6:.2f} MB of states "
            f"({total / 1e6:.2f} MB), gathered in {1e3 * exchange:.0f} ms over local TCP. "
            f"With N machines each receives (N - 1) / N of the {total / 1e6:.2f} MB per chunk: "
            f"at 1 Gbit/s about {8 * total / 1e9:.2f} s per chunk at most, against "
            f"{best['1x2']['seconds_per_chunk'][0]['compute']:.1f} s of compute per chunk "
            "on this machine's two devices, divided among the machines.\n",
            "## Extrapolation to N machines like this one (1 Gbit/s, chunks of 500 passes)\n",
            common.markdown_table(
                ["machines", "efficiency"],
                [[n, e] for n, e in extra["efficiency_on_n_machines"].items()],
            ),
        ]
    )


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="2 seeds, 200 passes, 1 round")
    parser.add_argument("--seeds", type=common.positive_int, help="default 30; smoke 2")
    parser.add_argument("--passes", type=common.positive_int, help="default 400; smoke 200")
    parser.add_argument(
        "--chunk-passes", type=common.positive_int, help="passes per chunk (default 100)"
    )
    parser.add_argument("--repeats", type=common.positive_int, help="rounds (default 2; smoke 1)")
    parser.add_argument("--out", type=Path, help="folder (default results/benchmarks)")
    args = parser.parse_args(argv)
    defaults = {"seeds": 30, "passes": 400, "chunk_passes": 100, "repeats": 2}
    if args.smoke:
        defaults.update(seeds=2, passes=200, repeats=1)
    common.fill_defaults(args, defaults)
    if args.passes % args.chunk_passes or args.passes < 2 * args.chunk_passes:
        common.fail("--passes must be a multiple of --chunk-passes, and at least two chunks")
    return args


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--worker"]:
        worker(argv[1:])
        return 0
    args = parse_args(argv)
    return common.run_and_write(
        "processes",
        common.output_folder(args.out, args.smoke),
        lambda: benchmark(args),
        to_markdown,
    )


if __name__ == "__main__":
    sys.exit(main())
