"""One sweep over many processes, and machines, with JAX's own distributed runtime.

`--coordinator HOST:PORT --num-processes N --process-id I` (or `--detect-cluster`, which
lets `jax.distributed` read them from SLURM, Open MPI and the other environments it
knows) make a run one of N processes: `start` initialises `jax.distributed` (gloo
collectives on the CPU) before JAX's backends start, and `jax.devices()` then lists every
process's devices, over which `Program`'s mesh deals out the experiments.

Only process 0 reads and writes the results folder; the others need the code and the
sweep file. What the processes exchange goes through `gather` (every chunk: the chunk's
metrics and the states that process 0 checkpoints) and `share_from_primary` (once, on
`--resume`: the restored checkpoint). Both move bits only, so the metrics are those of a
single-process run.

A process that cannot reach the coordinator exits with code 2 and one line after
`--connect-timeout` seconds; process 0 does so at once where the coordinator's port is
taken. Before any work every process learns, through `agree`, whether any of them cannot
start (a refused results folder, a bad sweep file, other options or another process
count than process 0's), and all exit with code 2 and one line. When a process dies, the
others' next exchange fails (or the runtime misses its heartbeats for
`--heartbeat-timeout` seconds and stops them), and they stop with one line; `exit_now`
skips the shutdown barrier, which would wait for it.
"""

from __future__ import annotations

import os
import socket
import sys
import time

import numpy as np

from jaxloc.runtime.cli import Parser, UsageError

# Process 0 writes the results and the figures after the last chunk while the others wait
# at the runtime's shutdown barrier; a process that dies meanwhile is still noticed by its
# missed heartbeats.
SHUTDOWN_TIMEOUT = 24 * 3600


class ClusterError(Exception):
    """The processes of a run could not start together: one line, exit code 2."""


class LostProcess(Exception):
    """Another process of the run stopped: one line, exit code 1."""


def add_arguments(parser) -> None:
    """The cluster options that every sweep command takes."""
    group = parser.add_argument_group(
        "more than one process (README, More than one machine)",
        "a run of N processes, each started with the same command and its own --process-id",
    )
    group.add_argument(
        "--coordinator", metavar="HOST:PORT", help="address of process 0, which all processes use"
    )
    group.add_argument("--num-processes", type=int, metavar="N", help="processes of the run")
    group.add_argument("--process-id", type=int, metavar="I", help="this process: 0 to N-1")
    group.add_argument(
        "--detect-cluster",
        action="store_true",
        help="take the settings not given from the cluster environment (e.g. SLURM's "
        "srun), as jax.distributed detects them",
    )
    group.add_argument(
        "--connect-timeout",
        type=int,
        default=120,
        metavar="SECONDS",
        help="give up when the processes have not all connected after this long (default 120)",
    )
    group.add_argument(
        "--heartbeat-timeout",
        type=int,
        default=100,
        metavar="SECONDS",
        help="stop when another process has been silent this long (default 100)",
    )


def parse_known(argv: list[str]):
    """The cluster options of a command line, ignoring the rest (read before the imports
    that start JAX, which a multi-process run must initialise first)."""
    parser = Parser(prog="python -m jaxloc.sweep", add_help=False)
    add_arguments(parser)
    return parser.parse_known_args(argv)[0]


def settings(args) -> dict | None:
    """The `jax.distributed.initialize` arguments the options ask for, None for a
    single-process run; raises `UsageError` for inconsistent ones."""
    given = {
        "--coordinator": args.coordinator,
        "--num-processes": args.num_processes,
        "--process-id": args.process_id,
    }
    for flag in ("--connect-timeout", "--heartbeat-timeout"):
        value = getattr(args, flag[2:].replace("-", "_"))
        if value < 1:
            raise UsageError(f"{flag} must be at least 1 second, got {value}")
    if not args.detect_cluster:
        if all(v is None for v in given.values()):
            return None
        missing = [flag for flag, v in given.items() if v is None]
        if missing:
            raise UsageError(
                f"{', '.join(missing)} missing: a run of several processes needs "
                "--coordinator, --num-processes and --process-id (or --detect-cluster)"
            )
    if args.num_processes is not None and args.num_processes < 1:
        raise UsageError(f"--num-processes must be at least 1, got {args.num_processes}")
    if args.process_id is not None and not (
        0 <= args.process_id < (args.num_processes or sys.maxsize)
    ):
        raise UsageError(
            f"--process-id {args.process_id} is out of range 0 to {args.num_processes - 1}"
        )
    if args.coordinator is not None:
        split_address(args.coordinator)
    if args.num_processes == 1 and not args.detect_cluster:
        return None
    return {
        "coordinator_address": args.coordinator,
        "num_processes": args.num_processes,
        "process_id": args.process_id,
        "initialization_timeout": args.connect_timeout,
        "heartbeat_timeout_seconds": args.heartbeat_timeout,
        "shutdown_timeout_seconds": SHUTDOWN_TIMEOUT,
    }


def split_address(address: str) -> tuple[str, int]:
    """`HOST:PORT` (an IPv6 host in brackets) -> `(host, port)`; raises `UsageError`."""
    host, _, port = address.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--coordinator {address!r} is not HOST:PORT (e.g. node01:7777)")
    return host, int(port)


def start(args) -> None:
    """Initialise `jax.distributed` where the options ask for several processes (once;
    nothing for a single-process run). Raises `UsageError` for bad options, or where JAX
    has started in this process already, and `ClusterError` where the coordinator cannot
    be reached within `--connect-timeout`."""
    kwargs = settings(args)
    if kwargs is None:
        return
    import jax

    if jax.distributed.is_initialized():
        return
    from jax._src import xla_bridge

    if getattr(xla_bridge, "_backends", None) != {}:
        raise UsageError(
            "a run of several processes must initialise JAX first: "
            "start it with python -m jaxloc.sweep"
        )
    if kwargs["coordinator_address"] is not None:
        if kwargs["process_id"] == 0:
            check_port_free(kwargs["coordinator_address"])
        else:
            wait_for_coordinator(kwargs["coordinator_address"], args.connect_timeout)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(**kwargs)
    except (ValueError, RuntimeError) as err:  # e.g. --detect-cluster outside a cluster
        where = (
            "; no cluster environment that jax.distributed knows (SLURM's srun, Open MPI, "
            "...) gave it: use --coordinator, --num-processes and --process-id"
            if args.detect_cluster
            else ""
        )
        raise UsageError(
            f"cannot start the processes: {str(err).splitlines()[0].rstrip('.')}{where}"
        ) from None


def check_port_free(address: str) -> None:
    """Raise `UsageError` where `address`'s port is taken on this machine: the runtime's
    coordinator, which process 0 starts there, would crash."""
    _, port = split_address(address)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is no owner
        try:
            probe.bind(("", port))
        except OSError as err:
            raise UsageError(
                f"--coordinator {address}: port {port} is taken on this machine "
                f"({err.strerror or err}); choose another port for every process"
            ) from None


def wait_for_coordinator(address: str, timeout: float) -> None:
    """Return once `address` accepts a connection; `ClusterError` after `timeout` seconds.
    JAX's runtime, which tries as long, would abort the process instead."""
    host, port = split_address(address)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=min(5.0, timeout)):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise ClusterError(
                    f"cannot reach the coordinator {address} within {timeout:g} s "
                    f"({err.strerror or err}); is process 0 running there?"
                ) from None
            time.sleep(0.2)


def start_from_argv(argv: list[str]) -> None:
    """`start` for `python -m jaxloc.sweep`, before its imports start JAX: bad options or
    an unreachable coordinator exit with code 2 and one line here."""
    try:
        start(parse_known(argv))
    except (UsageError, ClusterError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def count() -> int:
    """The run's processes (1 unless `start` initialised several)."""
    import jax

    return jax.process_count()


def index() -> int:
    """This process's index, 0 to `count() - 1`."""
    import jax

    return jax.process_index()


def is_primary() -> bool:
    """Whether this process is process 0, which reads and writes the results folder."""
    return index() == 0


def gather(tree):
    """Host numpy copies of a pytree of (global) arrays, on every process. In a
    multi-process run a lost process raises `LostProcess`."""
    import jax

    if count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    try:
        return multihost_utils.process_allgather(tree, tiled=True)
    except Exception as err:  # the collective's error names the lost peer, in its words
        raise lost(err) from None


def share_from_primary(tree):
    """Process 0's host pytree on every process, bit for bit (an all-gather, where JAX's
    `broadcast_one_to_all` sums and would turn -0.0 into 0.0); every process passes a
    tree of the same structure, shapes and dtypes."""
    if count() == 1:
        return tree
    import jax
    from jax.experimental import multihost_utils

    try:
        stacked = multihost_utils.process_allgather(tree)
    except Exception as err:
        raise lost(err) from None
    # Copies: the gathered arrays are read-only, and a resumed run writes into its metrics.
    return jax.tree.map(lambda a: np.array(a[0]), stacked)


# What each process tells the others before any work (`agree`), as one row of bytes: its
# error (if any), its `--num-processes`, a digest of its sweep and options, the error text.
DIGEST = slice(2, 34)
MESSAGE = slice(34, 34 + 1024)


def agree(error: str | None, digest: bytes, claimed: int | None) -> None:
    """Check, in every process at once, that the run can start: raise `UsageError` in all
    of them when one process has an `error` (the first by process order), when a process
    was told another `--num-processes` (`claimed`) than the run has, or when their sweeps
    or options (`digest`, 32 bytes) differ. A single-process run raises its own error."""
    if count() == 1:
        if error is not None:
            raise UsageError(error)
        return
    row = np.zeros(MESSAGE.stop, np.uint8)
    row[0] = error is not None
    row[1] = min(claimed or 0, 255)
    row[DIGEST] = np.frombuffer(digest, np.uint8)
    text = (error or "").encode()[: MESSAGE.stop - MESSAGE.start]
    row[MESSAGE.start : MESSAGE.start + len(text)] = np.frombuffer(text, np.uint8)
    rows = gather_rows(row)
    failed = np.flatnonzero(rows[:, 0])
    if failed.size:
        i = int(failed[0])
        text = bytes(rows[i, MESSAGE]).rstrip(b"\0").decode(errors="replace")
        raise UsageError(text if i == index() else f"process {i}: {text}")
    wrong = [i for i in range(count()) if rows[i, 1] not in (0, count())]
    if wrong:
        raise UsageError(
            f"process {wrong[0]} was started with --num-processes {rows[wrong[0], 1]}, but "
            f"the run has {count()} processes: give every process the same --num-processes"
        )
    differ = [i for i in range(count()) if not np.array_equal(rows[i, DIGEST], rows[0, DIGEST])]
    if differ:
        raise UsageError(
            f"process {differ[0]} was given another sweep, sweep file or options than "
            "process 0: start every process with the same command but its --process-id"
        )


def lost(err: Exception) -> LostProcess:
    """The error of an exchange that failed because another process stopped."""
    import jax

    return LostProcess(
        f"process {jax.process_index()} of {jax.process_count()}: another process stopped "
        f"({str(err).splitlines()[0]}); the run stopped: resume it with --resume"
    )


def processes() -> list[dict]:
    """Every process of the run: its index, machine and devices (an exchange, since each
    process knows only its own machine's name)."""
    import jax

    name = np.zeros(256, np.uint8)
    encoded = socket.gethostname().encode()[:256]
    name[: len(encoded)] = np.frombuffer(encoded, np.uint8)
    names = gather_rows(name)
    return [
        {
            "process": i,
            "node": bytes(names[i]).rstrip(b"\0").decode(errors="replace"),
            "devices": [str(d) for d in jax.devices() if d.process_index == i],
        }
        for i in range(count())
    ]


def gather_rows(row):
    """Each process's `row` (a host array of one shape), stacked in process order."""
    from jax.experimental import multihost_utils

    try:
        return np.asarray(multihost_utils.process_allgather(row))
    except Exception as err:
        raise lost(err) from None


def exit_now(code: int) -> None:
    """End a multi-process run's process that failed: flush and exit at once, since the
    runtime's shutdown would wait for the other processes, which may be gone or still
    running. A single-process run returns to the caller."""
    import jax

    if not jax.distributed.is_initialized():
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
