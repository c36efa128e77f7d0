"""What every experiment shares: the sweep section of its config, the plan it hands to
the program runner, and the keys derived from (configuration, seed) only."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc import config as config_lib
from jaxloc import elman, results
from jaxloc.checkpoints import Checkpoints, NoCheckpointError
from jaxloc.cli import SWEEPS
from jaxloc.config import ConfigError, require

# Pseudo configuration id for data drawn per seed and shared by every configuration.
DATA_STREAM = 2**32 - 1


@dataclasses.dataclass(frozen=True)
class SweepSection:
    seeds: int = 30
    passes: int = 20_000
    eval_every: int = 100
    chunk_passes: int = 500
    root_seed: int = 0


@dataclasses.dataclass(frozen=True)
class TrainingSection:
    lr: float = 0.001
    momentum: float = 0.5
    # The conventions of the thesis' toolkits, for ablation (protocol §4): a constant added
    # to the sigmoid's derivative in backprop, and biases drawn like the weights.
    derivative_offset: float = 0.0
    bias_init: str = "zero"  # or "uniform": U(-0.1, 0.1)


def check_sizes(name: str, values) -> None:
    """A configuration axis: positive, no duplicates."""
    require(all(v > 0 for v in values), f"{name} must all be > 0, got {list(values)}")
    require(len(set(values)) == len(values), f"{name} has duplicates: {list(values)}")


def check_training(t: TrainingSection) -> None:
    require(t.lr > 0, f"training.lr must be > 0, got {t.lr}")
    require(0 <= t.momentum < 1, f"training.momentum must be in [0, 1), got {t.momentum}")
    require(
        t.derivative_offset >= 0,
        f"training.derivative_offset must be >= 0, got {t.derivative_offset}",
    )
    require(
        t.bias_init in elman.BIAS_INITS,
        f"training.bias_init must be one of {', '.join(elman.BIAS_INITS)}, got {t.bias_init!r}",
    )


def require_plain_training(t: TrainingSection, sweep_name: str) -> None:
    """Refuse the ablation options of `TrainingSection` in a sweep that does not run them."""
    plain = TrainingSection(lr=t.lr, momentum=t.momentum)
    for name in ("derivative_offset", "bias_init"):
        require(
            getattr(t, name) == getattr(plain, name),
            f"training.{name} is not supported by the {sweep_name} sweep (only by grid_world)",
        )


def init_network(
    root_seed: int, row, n_in: int, n_hidden: int, horizon: int, bias_init: str = "zero"
):
    """Training state of one experiment: its Elman network, zero velocity, pass counter."""
    key = experiment_key(root_seed, row["config_id"], row["seed"])
    params = elman.init_params(jax.random.fold_in(key, 0), n_in, n_hidden, horizon, bias_init)
    return {"params": params, "velocity": elman.zeros_like(params), "passes": jnp.int32(0)}


def check_sweep(s: SweepSection) -> None:
    for name in ("seeds", "passes", "eval_every", "chunk_passes"):
        require(getattr(s, name) > 0, f"sweep.{name} must be > 0, got {getattr(s, name)}")
    require(s.root_seed >= 0, f"sweep.root_seed must be >= 0, got {s.root_seed}")
    require(
        s.chunk_passes % s.eval_every == 0,
        f"sweep.chunk_passes ({s.chunk_passes}) must be a multiple of sweep.eval_every "
        f"({s.eval_every})",
    )
    require(
        s.passes % s.chunk_passes == 0,
        f"sweep.passes ({s.passes}) must be a multiple of sweep.chunk_passes ({s.chunk_passes})",
    )


@dataclasses.dataclass(frozen=True)
class Group:
    """Experiments that share array shapes. `static` fixes the shapes (hashable);
    `rows` holds one entry per experiment (int32/float32 columns of equal length).

    `cost_column` names a column whose value sets the trip count of a loop in `block`
    (the grid world's training-log count). Experiments batched together with `vmap` run
    such a loop to the largest count among them, so `program.auto_strategies` picks
    batches of equal values; rows should then come in runs of equal value."""

    name: str
    static: Any
    rows: dict[str, np.ndarray]
    cost_column: str | None = None

    @property
    def size(self) -> int:
        return len(next(iter(self.rows.values())))


@dataclasses.dataclass(frozen=True)
class Plan:
    """Everything the runner needs: the groups, the data every experiment reads
    (replicated on every device), the metric names and the evaluation schedule."""

    groups: tuple[Group, ...]
    data: Any
    metric_names: tuple[str, ...]
    passes: int
    eval_every: int
    chunk_passes: int
    configurations: tuple[dict, ...]  # one dict of labels per configuration id
    unit: str = "pass"  # what `passes` counts (an RL sweep counts episodes)

    @property
    def n_evals(self) -> int:
        return self.passes // self.eval_every


def seed_groups(
    configurations: list[dict], sweep: SweepSection, training: TrainingSection, make_spec
) -> tuple[Group, ...]:
    """One group per `{"horizon", "hidden"}` configuration, its seeds as the rows;
    `make_spec(configuration)` gives the group's static spec."""
    groups = []
    for cid, c in enumerate(configurations):
        records = [
            {"config_id": cid, "seed": seed, "lr": training.lr, "momentum": training.momentum}
            for seed in range(sweep.seeds)
        ]
        groups.append(
            Group(name=f"n{c['horizon']}_h{c['hidden']}", static=make_spec(c), rows=table(records))
        )
    return tuple(groups)


def experiment_key(root_seed: int, config_id, seed) -> jax.Array:
    """`fold_in(fold_in(root, config_id), seed)`: a key per experiment that does not depend
    on which other experiments run (docs/running.md, *How a sweep becomes one program*)."""
    root = jax.random.key(root_seed)
    return jax.random.fold_in(jax.random.fold_in(root, config_id), seed)


def data_key(root_seed: int, seed) -> jax.Array:
    """Key of the data of one seed, shared by all configurations (paired comparison)."""
    return experiment_key(root_seed, DATA_STREAM, seed)


def table(records: list[dict]) -> dict[str, np.ndarray]:
    """Columns from a list of per-experiment dicts of numbers."""
    columns = {}
    for name in records[0]:
        values = np.array([r[name] for r in records])
        columns[name] = values.astype(np.float32 if values.dtype.kind == "f" else np.int32)
    return columns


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


def final_states(folder: Path, sweep: SweepSection) -> list:
    """Per group, the training states (numpy) of a finished run's last checkpoint."""
    store = Checkpoints(Path(folder).resolve() / "checkpoints", create=False)
    try:
        saved = store.restore_latest()
    except NoCheckpointError as err:
        raise ConfigError(str(err)) from None
    finally:
        store.close()
    n_chunks = sweep.passes // sweep.chunk_passes
    if int(saved["next_chunk"]) != n_chunks:
        raise ConfigError(
            f"the newest checkpoint in {folder} is from chunk "
            f"{int(saved['next_chunk'])} of {n_chunks}, not the end of the run"
        )
    return saved["states"]
