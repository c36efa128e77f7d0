"""A results folder's run as the commands see it: the command that makes it, its
configuration once finished, its final states, and paths shown as a user types them."""

from __future__ import annotations

import json
from pathlib import Path

from jaxloc.runtime import config as config_lib
from jaxloc.runtime import results
from jaxloc.runtime.checkpoints import Checkpoints, NoCheckpointError
from jaxloc.runtime.cli import SWEEPS
from jaxloc.runtime.config import ConfigError


def finished_run_config(folder: Path, sweep_name: str, cls):
    """The configuration (an instance of `cls`) of the finished `sweep_name` run in
    `folder`; a `ConfigError` naming the command that makes or finishes it otherwise."""
    folder = Path(folder).resolve()
    saved = None
    if (folder / "config.json").is_file():
        try:
            saved = json.loads((folder / "config.json").read_text())
        except (ValueError, UnicodeDecodeError) as err:
            raise ConfigError(f"{folder / 'config.json'} is unreadable ({err})") from None
        try:  # first: the command suggested below must not replace another sweep's run
            if not isinstance(saved, dict):
                raise ConfigError("not a table")
            cfg = config_lib.from_dict(cls, saved)
        except ConfigError as err:
            raise ConfigError(
                f"{folder} holds a run that is not a {sweep_name} run "
                f"({folder / 'config.json'}: {err})"
            ) from None
    make = make_command(folder, sweep_name, cls, saved)
    if saved is None or not (folder / "checkpoints").is_dir():
        missing = "checkpoints/ is" if saved is not None else "config.json and checkpoints/ are"
        # Committed results come without their checkpoints: rerunning replaces them. A
        # folder without config.json may hold anything: no --force is suggested there.
        force = " --force" if saved is not None else ""
        raise ConfigError(
            f"no {sweep_name} run with checkpoints in {folder} ({missing} "
            f"missing); make it with: {make}{force}"
        )
    if not (folder / "metrics.npz").is_file():
        raise ConfigError(
            f"the {sweep_name} run in {folder} is unfinished; finish it with: {make} --resume"
        )
    return cfg


def make_command(folder: Path, sweep_name: str, cls, saved: dict | None) -> str:
    """The `jaxloc.sweep` command that makes the `sweep_name` run in `folder`: from the
    shipped sweep file (paper or quick profile) whose configuration is `saved` (the run's
    config.json), else from the sweep's own file."""
    sweep_file, quick = SWEEPS / f"{sweep_name}.toml", folder.name == "quick"
    if saved is not None:
        candidates = [(path, q) for path in sorted(SWEEPS.glob("*.toml")) for q in (False, True)]
        for path, q in candidates:
            try:
                cfg = config_lib.load(path, cls, quick=q)
            except ConfigError:
                continue  # another experiment's sweep file
            if config_lib.matches(saved, cfg):
                sweep_file, quick = path, q
                break
    words = ["python -m jaxloc.sweep", sweep_name]
    if sweep_file.stem != sweep_name:
        words.append(f"--config {shown(sweep_file)}")
    if quick:
        words.append("--quick")
    if folder != results.default_folder(sweep_file, quick).resolve():
        words.append(f"--out {shown(folder)}")
    return " ".join(words)


def shown(path: Path) -> str:
    """`path` as a command typed here would give it: relative below the current folder; a
    shipped sweep file as `sweeps/NAME.toml` where that reaches it (in the repository)."""
    path = Path(path).resolve()
    typed = Path("sweeps") / path.name
    if path.parent == SWEEPS and typed.resolve() == path:
        return str(typed)
    return str(path.relative_to(Path.cwd())) if path.is_relative_to(Path.cwd()) else str(path)


def final_states(folder: Path, passes: int, chunk_passes: int) -> list:
    """Per group, the training states (numpy) of the last checkpoint of a finished run of
    `passes` in chunks of `chunk_passes`."""
    store = Checkpoints(Path(folder).resolve() / "checkpoints", create=False)
    try:
        saved = store.restore_latest()
    except NoCheckpointError as err:
        raise ConfigError(str(err)) from None
    finally:
        store.close()
    n_chunks = passes // chunk_passes
    if int(saved["next_chunk"]) != n_chunks:
        raise ConfigError(
            f"the newest checkpoint in {folder} is from chunk "
            f"{int(saved['next_chunk'])} of {n_chunks}, not the end of the run"
        )
    return saved["states"]
