"""Run a sweep: `python -m jaxloc.sweep NAME [--quick] [--out DIR] [--resume] ...`.

Reads the sweep file NAME.toml shipped with jaxloc (`jaxloc/sweeps/`, which `sweeps/` of
the repository links to) or the one `--config` gives, builds the experiment's plan,
compiles the whole sweep as one program, and runs it chunk by chunk: a progress bar, an
orbax checkpoint and a NaN check after every chunk. `--resume` continues from the newest
good checkpoint and gives bit-identical results. Bad input exits with code 2 and one line,
writing nothing. `--coordinator`, `--num-processes` and `--process-id` make the run one of
several processes, on one machine or many (`jaxloc.runtime.distributed`); process 0 writes the
results, which are those of a single-process run.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import shlex
import shutil
import signal
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

from jaxloc.runtime import distributed
from jaxloc.runtime.cli import SWEEPS, Parser, UsageError, check_out_folder, use_every_core

if __name__ == "__main__":  # `python -m jaxloc.sweep`: before the imports below start JAX
    use_every_core()
    distributed.start_from_argv(sys.argv[1:])

from jaxloc.experiments import EXPERIMENTS  # noqa: E402
from jaxloc.runtime import config as config_lib  # noqa: E402
from jaxloc.runtime import results  # noqa: E402
from jaxloc.runtime.checkpoints import Checkpoints, NoCheckpointError  # noqa: E402
from jaxloc.runtime.config import ConfigError  # noqa: E402
from jaxloc.runtime.protocol import Experiment  # noqa: E402
from jaxloc.runtime.runs import shown  # noqa: E402


def parse_args(argv):
    parser = Parser(
        prog="python -m jaxloc.sweep",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("name", help=f"sweep to run: {', '.join(EXPERIMENTS)}")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="the [quick] profile of the sweep file (minutes, not hours)",
    )
    files = parser.add_mutually_exclusive_group()
    files.add_argument(
        "--config", type=Path, help="sweep file (default NAME.toml of jaxloc's, in jaxloc/sweeps)"
    )
    files.add_argument(
        "--profile",
        help="jaxloc's sweep file NAME_PROFILE.toml instead of NAME.toml (e.g. sonar "
        "--profile reduced: sonar_reduced.toml, writing results/sonar_reduced)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="results folder (default results/ of the current folder and the sweep file's "
        "name, e.g. results/grid_world, or results/grid_world/quick)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its newest checkpoint"
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace the results already in --out (they are deleted as the run starts)",
    )
    parser.add_argument(
        "--strategy",
        default="auto",
        help="batch strategy: auto (per platform), vmap, map or chunkK; "
        "vmap+E and chunkK+E add E padding copies to each batch",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    distributed.add_arguments(parser)
    return parser.parse_args(argv)


def resolve_together(args):
    """`resolve` in every process of the run, which all stop with the first one's error
    (process 0's alone checks `--out`), or when their sweeps, options or process counts
    disagree (`distributed.agree`)."""
    try:
        resolved, error = resolve(args), None
    except (ConfigError, UsageError) as err:
        resolved, error = None, str(err)
    distributed.agree(error, run_digest(args), args.num_processes)
    return resolved


def sweep_file(args) -> Path:
    """The sweep file of `args`: `--config`, or jaxloc's own for the sweep and `--profile`."""
    if args.config is not None:
        return args.config
    return SWEEPS / (f"{args.name}_{args.profile}.toml" if args.profile else f"{args.name}.toml")


def profiles(name: str) -> list[str]:
    """The profiles of sweep `name` among jaxloc's sweep files: `NAME_PROFILE.toml` that
    is neither another sweep's file (`sonar_rl.toml`, `sonar_rl_reduced.toml`) nor an
    ablation file."""
    longer = [e for e in EXPERIMENTS if e.startswith(f"{name}_")]
    found = []
    for path in sorted(SWEEPS.glob(f"{name}_*.toml")):
        if any(path.stem == e or path.stem.startswith(f"{e}_") for e in longer):
            continue
        if "variants" not in tomllib.loads(path.read_text(encoding="utf-8")):
            found.append(path.stem[len(name) + 1 :])
    return found


def run_digest(args) -> bytes:
    """What every process of a run must share: the sweep, its file and the options that
    change the work (32 bytes)."""
    path = sweep_file(args)
    try:
        text = path.read_bytes()
    except OSError:
        text = b""
    options = [args.name, args.quick, args.resume, args.force, args.strategy]
    return hashlib.sha256(json.dumps(options).encode() + b"\0" + text).digest()


def resolve(args):
    """Validate everything before anything is written. Returns (experiment, cfg, out)."""
    if args.name not in EXPERIMENTS:
        raise UsageError(
            f"unknown sweep {args.name!r} (known: {', '.join(EXPERIMENTS)}){file_hint(args.name)}"
        )
    if args.resume and args.force:
        raise UsageError("--resume and --force exclude each other")
    from jaxloc.runtime.program import parse_strategy

    if args.strategy != "auto":
        try:
            parse_strategy(args.strategy)
        except ValueError as err:
            raise UsageError(str(err)) from None
    experiment = EXPERIMENTS[args.name]
    path = sweep_file(args)
    if args.profile and not path.is_file():
        raise UsageError(
            f"sweep {args.name} has no profile {args.profile!r} "
            f"(known: {', '.join(profiles(args.name)) or 'none'})"
        )
    cfg = config_lib.load(path, experiment.Config, quick=args.quick)
    experiment.validate(cfg)
    out = args.out or results.default_folder(path, args.quick)
    out = out.resolve()
    source = source_folder(cfg)
    if source == out:
        raise UsageError(
            f"--out {out} is the run this sweep reads (source.results); write elsewhere"
        )
    if distributed.is_primary():  # the only process that reads or writes `out`
        check_results_folder(args, experiment, cfg, out, source)
    return experiment, cfg, out


def check_results_folder(args, experiment: Experiment, cfg, out: Path, source: Path | None) -> None:
    """`out` can take this run: a new run's holds no results (unless `--force`), a
    resumed run's holds checkpoints of the same configuration."""
    check_out_folder(out)
    held = [f for f in (*result_files(experiment), "checkpoints") if (out / f).exists()]
    if args.resume:
        if not (out / "checkpoints").is_dir() or not (out / "config.json").is_file():
            raise UsageError(f"--resume: {out} holds no checkpointed run")
        try:
            saved = json.loads((out / "config.json").read_text())
        except (ValueError, UnicodeDecodeError) as err:
            raise UsageError(f"--resume: {out / 'config.json'} is unreadable ({err})") from None
        if not config_lib.matches(saved, cfg):
            raise UsageError(f"--resume: the configuration differs from the run in {out}")
        began_on = (earlier_runs(out) or [{}])[-1].get("source")
        if source is not None and isinstance(began_on, dict):
            # A resume of the source (which trains nothing once it is finished) keeps the
            # record this run started from among its earlier ones; a new run does not.
            same = [
                (r.get("git_commit"), r.get("finished"))
                for r in earlier_runs(source)
                if isinstance(r, dict)
            ]
            if (began_on.get("git_commit"), began_on.get("finished")) not in same:
                raise UsageError(
                    f"--resume: {source} no longer holds the run this run "
                    f"started from (that one finished "
                    f"{began_on.get('finished')}); start again with --force"
                )
    elif held and not args.force:
        raise UsageError(
            f"{out} already holds results ({', '.join(held)}); "
            "use --resume to continue that run or --force to replace it"
        )


def source_folder(cfg) -> Path | None:
    """The run a sweep reads (`source.results`), for the sweeps that read one."""
    source = getattr(getattr(cfg, "source", None), "results", None)
    return None if source is None else results.source_folder(source).resolve()


def file_hint(name: str) -> str:
    """How to run the shipped file NAME.toml when NAME is a sweep file rather than a sweep
    (e.g. sonar_reduced), or an ablation file (e.g. fidelity)."""
    path = SWEEPS / f"{name}.toml"
    try:
        is_ablation = "variants" in tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return ""
    if is_ablation:
        return f"; {shown(path)} is an ablation file: python -m jaxloc.ablation {name}"
    for sweep_name, experiment in EXPERIMENTS.items():
        try:
            config_lib.load(path, experiment.Config)
        except ConfigError:
            continue
        return (
            f"; {shown(path)} is a {sweep_name} sweep file: python -m jaxloc.sweep "
            f"{sweep_name} --config {shown(path)}"
        )
    return ""


def result_files(experiment: Experiment) -> tuple[str, ...]:
    """Files a run of `experiment` writes (what `--force` replaces)."""
    return (*results.RESULT_FILES, *experiment.EXTRA_FILES)


def earlier_runs(out: Path) -> list[dict]:
    """The provenance records of the runs that made the checkpoints in `out`, oldest first
    (those `provenance.json` holds; none if it is missing or unreadable)."""
    last = results.read_provenance(out)
    return [*last.pop("earlier", []), last] if last else []


@contextlib.contextmanager
def interrupts_held(what: str):
    """Hold a first Ctrl-C back until the block (doing `what`) is done, then raise it; a
    second one raises at once. Only where Ctrl-C would raise KeyboardInterrupt (Python's
    own handler, in the main thread): an ignored or otherwise handled SIGINT stays so."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return
    caught = []

    def hold(signum, frame):
        if caught:
            raise KeyboardInterrupt
        caught.append(True)
        print(f"\nCtrl-C: {what} first (Ctrl-C again to stop at once)", file=sys.stderr)

    signal.signal(signal.SIGINT, hold)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if caught:
        raise KeyboardInterrupt


class Interrupted(Exception):
    """Ctrl-C during a run; the message says how to go on."""


def interrupted_message(argv: list[str], saved_chunks: int | None, n_chunks: int) -> str:
    """How to go on after an interrupt, given the chunks the checkpoints in `--out` hold
    for this run (None: the run has not changed `--out`)."""
    if saved_chunks is None:
        return "interrupted: nothing was lost; run the same command again"
    if saved_chunks == 0:
        force = "" if "--force" in argv else " with --force"
        return (
            "interrupted before the first chunk was checkpointed: nothing to resume; "
            f"run the same command{force} to start again"
        )
    again = [a for a in argv if a != "--force"] + ([] if "--resume" in argv else ["--resume"])
    return (
        f"interrupted with {saved_chunks} of {n_chunks} chunks checkpointed: continue "
        f"with python -m jaxloc.sweep {shlex.join(again)}"
    )


def run(args, argv: list[str]) -> Path:
    experiment, cfg, out = resolve_together(args)
    import jax
    from tqdm import tqdm

    from jaxloc.runtime.program import Program, auto_strategies

    started = time.perf_counter()
    plan = experiment.make_plan(cfg)
    platform_name = jax.devices()[0].platform
    strategies = (
        auto_strategies(experiment, plan, platform_name)
        if args.strategy == "auto"
        else [args.strategy] * len(plan.groups)
    )
    try:  # Program checks each strategy against its group (`program.check_strategies`)
        program = Program(experiment, plan, strategies)
    except ValueError as err:
        raise UsageError(f"--strategy {err}") from None
    n_chunks = plan.passes // plan.chunk_passes
    primary = distributed.is_primary()  # process 0: the one that writes `out`
    earlier = earlier_runs(out) if args.resume and primary else []
    commit = results.imported_commit()  # the code this process imported
    source = source_folder(cfg)
    read = {} if source is None or not primary else {"source": results.source_run(source)}
    cluster = {"processes": distributed.processes()} if distributed.count() > 1 else {}
    # Chunks the checkpoints in `out` hold for this run: None while a resumed run has not
    # yet restored (its old checkpoints stand), 0 once a new run may have written there.
    saved = None if args.resume else 0
    checkpoints = None

    def record(**fields) -> None:
        """Write `provenance.json` (process 0): this run's command, code, machine(s) and
        `fields` (which may set `finished` to None), and `earlier`, the records of the
        runs it resumed."""
        if not primary:
            return
        results.atomic_write_json(
            out / "provenance.json",
            results.provenance(
                "python -m jaxloc.sweep " + shlex.join(argv),
                time.perf_counter() - started,
                commit,
                sweep=args.name,
                resumed_from_chunk=first_chunk if args.resume else None,
                devices=[str(d) for d in program.devices],
                strategies={g.name: s for g, s in zip(plan.groups, strategies)},
                experiments=sum(program.sizes),
                **cluster,
                **read,
                **fields,
                **({"earlier": earlier} if earlier else {}),
            ),
        )

    try:
        states, metrics, first_chunk, checkpoints = start(args, cfg, out, program)
        saved = first_chunk
        # Until the run finishes, the record says how far it got (rewritten after every
        # checkpoint): a run resumed from it keeps it in `earlier`.
        record(finished=None, checkpointed_chunks=saved)
        compile_seconds = program.compile(states)
        faults_seen: set = set()
        per_chunk = program.evals_per_chunk
        train_started = time.perf_counter()
        with tqdm(
            total=plan.passes,
            initial=first_chunk * plan.chunk_passes,
            unit=plan.unit,
            desc=f"{args.name} ({sum(program.sizes)} experiments)",
            mininterval=5,
            file=sys.stderr,
            disable=not primary,
        ) as bar:  # closed before an interrupt's message
            for chunk in range(first_chunk, n_chunks):
                states, values = program.chunk(states, chunk * per_chunk)
                for m, v in zip(metrics, values):
                    m[:, chunk * per_chunk : (chunk + 1) * per_chunk] = v
                if primary:
                    report_faults(plan, metrics, (chunk + 1) * per_chunk, faults_seen, bar)
                host_states = program.to_host(states)  # gathered by every process
                with interrupts_held(f"finishing checkpoint {chunk + 1}"):  # whole, and counted
                    if primary:
                        checkpoints.save(
                            chunk + 1,
                            {
                                "states": host_states,
                                "metrics": metrics,
                                "next_chunk": np.array(chunk + 1),
                            },
                        )
                    saved = chunk + 1
                    record(finished=None, checkpointed_chunks=saved)
                bar.update(plan.chunk_passes)
        # `finish` works on the final networks (e.g. control rollouts), in process 0.
        final = program.to_host(states) if experiment.finish is not None else None
        if not primary:
            return out
        checkpoints.close()
        train_seconds = time.perf_counter() - train_started

        if final is not None:
            experiment.finish(cfg, plan, final, out)
        write_results(out, plan, metrics)
        record(compile_seconds=round(compile_seconds, 2), run_seconds=round(train_seconds, 2))
        if not args.no_figures:
            from jaxloc import plots

            plots.plot_sweep(args.name, out)
    except KeyboardInterrupt:
        if checkpoints is not None:
            checkpoints.close()  # a save in flight finishes, rather than failing at exit
            record(finished=None, checkpointed_chunks=saved, interrupted=True)
        raise Interrupted(interrupted_message(argv, saved, n_chunks)) from None
    return out


def start(args, cfg, out: Path, program):
    """Prepare `out` (replacing its results with `--force`, writing `config.json`) and the
    states to train from: `(states, metrics, first_chunk, checkpoints)`, restored from the
    newest checkpoint with `--resume`. In a run of several processes process 0 alone
    prepares `out` and holds the checkpoints (None elsewhere); the others get the
    checkpoint it restored, so that all resume from the same chunk."""
    plan = program.plan
    metrics = [
        np.full((g.size, plan.n_evals, len(plan.metric_names)), np.nan, np.float32)
        for g in plan.groups
    ]
    states = program.init()
    if not distributed.is_primary():
        if not args.resume:
            return states, metrics, 0, None
        target = {"states": program.to_host(states), "metrics": metrics, "next_chunk": np.array(0)}
        return resumed(program, distributed.share_from_primary(target), None)
    if args.force:
        for name in (*result_files(program.experiment), "checkpoints", "figures"):
            target = out / name
            shutil.rmtree(target) if target.is_dir() else target.unlink(missing_ok=True)
        kept = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
        if kept:  # e.g. an analysis of the replaced run, which no longer matches it
            print(
                f"note: --force kept what this sweep does not write in {out}: {', '.join(kept)}",
                file=sys.stderr,
            )
    out.mkdir(parents=True, exist_ok=True)
    if not args.resume:
        results.atomic_write_json(out / "config.json", config_lib.to_dict(cfg))
    checkpoints = Checkpoints(out / "checkpoints")
    if not args.resume:
        return states, metrics, 0, checkpoints
    target = {"states": program.to_host(states), "metrics": metrics, "next_chunk": np.array(0)}
    try:
        restored = checkpoints.restore_latest(target)
    except NoCheckpointError as err:
        raise UsageError(f"--resume: {err}") from None
    return resumed(program, distributed.share_from_primary(restored), checkpoints)


def resumed(program, restored, checkpoints):
    """`start`'s result from a restored checkpoint tree (its metrics copied: the run
    writes into them)."""
    return (
        program.to_device(restored["states"]),
        [np.array(m) for m in restored["metrics"]],
        int(restored["next_chunk"]),
        checkpoints,
    )


def write_results(out: Path, plan, metrics) -> None:
    """`metrics.npz` and its summary (`summary.json`, `summary.md`)."""
    arrays = results.metrics_arrays(
        np.concatenate(metrics),
        plan.metric_names,
        plan.eval_every * np.arange(1, plan.n_evals + 1),
        np.concatenate([g.rows["config_id"] for g in plan.groups]),
        np.concatenate([g.rows["seed"] for g in plan.groups]),
        plan.configurations,
        plan.unit,
    )
    results.atomic_write_npz(out / "metrics.npz", **arrays)
    summary = results.summarize(arrays)
    results.atomic_write_json(out / "summary.json", summary)
    results.atomic_write_bytes(out / "summary.md", results.summary_markdown(summary).encode())


def report_faults(plan, metrics, filled: int, seen: set, bar) -> None:
    """Name every experiment whose first `filled` evaluations hold a NaN or Inf (once each)."""
    for group, m in zip(plan.groups, metrics):
        for i in np.where(~np.isfinite(m[:, :filled]).all(axis=(1, 2)))[0]:
            key = (int(group.rows["config_id"][i]), int(group.rows["seed"][i]))
            if key not in seen:
                seen.add(key)
                bar.write(
                    f"warning: non-finite metrics in configuration {key[0]} "
                    f"{plan.configurations[key[0]]}, seed {key[1]}"
                )


def main(argv=None) -> int:
    use_every_core()  # where JAX has not started yet (see `cli.use_every_core`)
    code = run_command(sys.argv[1:] if argv is None else list(argv))
    if code:  # a failed process of several ends here (`distributed.exit_now`)
        distributed.exit_now(code)
    return code


def run_command(argv: list[str]) -> int:
    """Run the sweep `argv` asks for; the exit code."""
    try:
        args = parse_args(argv)
        distributed.start(args)  # done already by `python -m jaxloc.sweep`
        out = run(args, argv)
    except (ConfigError, UsageError, distributed.ClusterError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except distributed.LostProcess as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # before the run started writing
        print(interrupted_message(argv, None, 0), file=sys.stderr)
        return 130
    except Interrupted as err:
        print(err, file=sys.stderr)
        return 130
    if distributed.is_primary():
        print(f"results in {out}")
    else:
        print(f"process {distributed.index()} done: process 0 writes the results in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
