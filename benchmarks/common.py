"""Shared helpers of the benchmark scripts: forced CPU devices, machine info, command-line
options, output folder, and writing a result as JSON plus a Markdown table.

Import this module before JAX: `force_cpu_devices()` must run before `import jax`.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import math
import os
import platform
import re
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from jaxloc.runtime.results import (  # no JAX import: safe before force_cpu_devices
    cpu_model,
    git_commit,
)

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "results" / "benchmarks"


def force_cpu_devices(count: int = 2) -> None:
    """Ask XLA for `count` host CPU devices, replacing any count already in `XLA_FLAGS`.

    Must run before JAX is imported, unless the count is already set (raises
    `RuntimeError` otherwise): a script may import another that forced the same count.
    """
    flag = f"--xla_force_host_platform_device_count={count}"
    if "jax" in sys.modules:
        if flag in os.environ.get("XLA_FLAGS", "").split():
            return
        raise RuntimeError("force_cpu_devices must run before jax is imported")
    flags = re.sub(
        r"--xla_force_host_platform_device_count=\S*", "", os.environ.get("XLA_FLAGS", "")
    )
    os.environ["XLA_FLAGS"] = f"{flags.strip()} {flag}"


def machine_info() -> dict:
    """What produced a measurement: machine, versions, devices, date, commit."""
    import jax
    import numpy as np

    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "load_average_1min_at_start": round(os.getloadavg()[0], 2),
        "node": platform.node(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "jax": jax.__version__,
        "jaxlib": importlib.metadata.version("jaxlib"),
        "devices": [str(d) for d in jax.devices()],
        "device_kind": jax.devices()[0].device_kind,  # e.g. the GPU's model
        "xla_flags": os.environ.get("XLA_FLAGS", "").strip(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(),
    }


def command_line() -> str:
    """The exact command that is running, as a shell would take it."""
    return shlex.join(["python", *sys.argv])


def positive_int(text: str) -> int:
    """argparse type of counts and sizes: an integer of at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def positive_ints(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated integers of at least 1."""
    return tuple(positive_int(v) for v in text.split(","))


def fill_defaults(args: argparse.Namespace, defaults: dict) -> None:
    """Give every option of `defaults` that the command line left unset (None) its default,
    so that a profile such as `--smoke` sets sizes without overriding those asked for."""
    for name, value in defaults.items():
        if getattr(args, name, None) is None:
            setattr(args, name, value)


def fail(message: str) -> NoReturn:
    """Bad use of a benchmark: one line, exit code 2 (as for a bad option)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def output_folder(out: Path | None, smoke: bool) -> Path:
    """`--out`, else results/benchmarks (full runs) or a fresh temporary folder (smoke).

    A smoke run never writes into results/: asking for that `fail`s, as does a file.
    """
    if out is None:
        out = Path(tempfile.mkdtemp(prefix="jaxloc-bench-smoke-")) if smoke else RESULTS
    out = out.resolve()
    if smoke and out.is_relative_to(REPO / "results"):
        fail(f"--smoke must not write into results/ (got --out {out})")
    blocking = next((p for p in (out, *out.parents) if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        fail(f"--out {out}: {blocking} is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def check_finite(obj, where: str = "result") -> None:
    """Raise `ValueError` if any float in a nested dict/list is NaN or infinite."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            check_finite(value, f"{where}.{key}")
    elif isinstance(obj, list | tuple):
        for i, value in enumerate(obj):
            check_finite(value, f"{where}[{i}]")
    elif isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"{where} is {obj}")


def refuse_unrunnable(plan, strategy: str, n_devices: int, option: str) -> None:
    """Exit with one line naming `option` when `strategy` cannot run `plan`'s groups on
    `n_devices` (`program.check_strategies`); called before anything compiles."""
    from jaxloc.runtime.program import check_strategies

    try:
        check_strategies(plan, [strategy] * len(plan.groups), n_devices)
    except ValueError as err:
        fail(f"{option}: {err}")


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A GitHub Markdown table; floats are printed with 3 significant digits or more."""

    def cell(value) -> str:
        if isinstance(value, float):
            return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
        return str(value)

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def machine_markdown(info: dict, command: str) -> str:
    """A short Markdown paragraph naming the machine and the command."""
    return (
        f"Command: `{command}`\n\n"
        f"Machine: {info['cpu']}, {info['cores']} cores (1-min load "
        f"{info['load_average_1min_at_start']} at start); JAX {info['jax']}, NumPy "
        f"{info['numpy']}, devices {', '.join(info['devices'])} "
        f"({info['device_kind']}); {info['date']}; "
        f"commit {info['git_commit']}.\n"
    )


def write_result(out: Path, name: str, result: dict, markdown: str) -> tuple[Path, Path]:
    """Write `out/NAME.json` and `out/NAME.md`; returns both paths."""
    check_finite(result)
    json_path, md_path = out / f"{name}.json", out / f"{name}.md"
    json_path.write_text(json.dumps(result, indent=2) + "\n")
    md_path.write_text(markdown)
    return json_path, md_path


def compile_ahead(fn, args) -> tuple:
    """`jax.jit(fn)` compiled ahead of time for `args`: `(compiled, seconds taken)`."""
    import jax

    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - start


def time_runs(fn, args, repeats: int) -> tuple[float, list[float], object]:
    """Run `fn(*args)` once untimed, then `repeats` timed runs, each waited for.
    Returns `(first run seconds, [run seconds], last output)`."""
    import jax

    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return first, times, out


def run_and_write(
    name: str, out: Path, benchmark: Callable[[], dict], markdown: Callable[[dict, dict, str], str]
) -> int:
    """Note the command and the machine (before the run, so the load is the load at the
    start), run `benchmark()`, write `out/NAME.json` and `.md`. Returns exit code 0."""
    command, info = command_line(), machine_info()
    result = {"command": command, "machine": info, **benchmark()}
    paths = write_result(out, name, result, markdown(result, info, command))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
