"""What jaxloc's commands share: the sweep files, bad use reported as one line, the checks
on `--out`, one CPU device per core."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"
# The sweep files shipped with jaxloc (package data; `sweeps/` of the repository links here).
SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


class UsageError(Exception):
    """Bad command-line use: reported as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are `UsageError`s and which takes no abbreviated
    options (the command printed after Ctrl-C edits the flags by name)."""

    def __init__(self, **kwargs):
        super().__init__(allow_abbrev=False, **kwargs)

    def error(self, message):
        raise UsageError(f"{message} (see {self.prog} --help)")


def check_out_folder(out: Path) -> None:
    """`out` must be a folder or not exist, below folders only."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    blocking = next((p for p in out.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise UsageError(f"--out {out}: {blocking} is a file, not a folder")


def check_analysis_folder(out: Path, written: str, force: bool) -> None:
    """`--out` of an analysis of finished runs: a folder (`check_out_folder`) that holds
    no sweep's run, whose `provenance.json` the analysis would replace, and, unless
    `force`, not the analysis' own file `written` of an earlier run."""
    check_out_folder(out)
    if any((out / f).exists() for f in ("metrics.npz", "config.json")):
        raise UsageError(
            f"--out {out} holds a sweep's run, whose provenance.json this would replace; "
            "write elsewhere"
        )
    if (out / written).exists() and not force:
        raise UsageError(f"{out} already holds results; use --force to replace them")


def use_every_core() -> None:
    """One CPU device per core, so that a sweep's experiments shard over all cores: adds
    `--xla_force_host_platform_device_count=<cores>` to `XLA_FLAGS`, unless a count is
    there already or JAX's backends have started (the flag would not apply any more).
    For the commands alone: importing jaxloc leaves the environment as it is. Importing
    some of jaxloc's dependencies starts JAX (gymnax does), so `python -m jaxloc.sweep`
    and `python -m jaxloc.ablation` call this before their imports, and `main()` again."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICE_COUNT_FLAG.lstrip("-") in flags:
        return
    from jax._src import xla_bridge  # importing JAX starts no backend

    if getattr(xla_bridge, "_backends", None) != {}:  # started (or unknowable): leave it
        return
    os.environ["XLA_FLAGS"] = f"{flags} {DEVICE_COUNT_FLAG}={os.cpu_count()}".strip()
