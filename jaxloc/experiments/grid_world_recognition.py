"""Which path am I on? Grid-world recognition by a bank of anticipation networks.

Per seed, one network per path trains on that path's teacher logs in the seed's world
(every network of every seed and path in one program: the path is one more group of the
batch, each group looping to its own path's longest log). Each evaluation scores every
network's offline error on its own path and its online error on held-out drives of its
own and of the other paths. After training, `finish` chooses the bank's score on the
validation drives and runs every test drive through each seed's bank
(`jaxloc.algorithms.recognition`) and through the nearest-window baseline, and writes
`recognition.npz`, `recognition.json` and `recognition.md` (`recognition_common`).
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.envs import grid_world
from jaxloc.experiments import common, recognition_common
from jaxloc.experiments import grid_world as grid_experiment
from jaxloc.models import elman
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Group, Plan, table

METRICS = ("train", "held_out", "online_own", "online_others", "train_loss")
EXTRA_FILES = recognition_common.EXTRA_FILES  # written by `finish`


@dataclasses.dataclass(frozen=True)
class GridSection:
    horizon: int = 10
    hidden: tuple[int, ...] = (80,)
    train_logs: tuple[int, ...] = (10,)
    paths: tuple[str, ...] = tuple(grid_world.PATH_RUNS)


@dataclasses.dataclass(frozen=True)
class RecognitionSection:
    drives: int = 10  # held-out test drives per path
    # [ours] held-out drives per path on which the bank's score is chosen (and calibrated)
    validation_drives: int = 10
    # [ours] Steps of online error each network is scored on. The default covers the whole
    # drive so far: the network whose error "stays lowest" along the drive wins.
    window: int = 200
    baseline_window: int = 10  # [ours] steps of the nearest-window baseline


@dataclasses.dataclass(frozen=True)
class Config:
    sweep: common.SweepSection = common.SweepSection(eval_every=500, chunk_passes=2000)
    grid: GridSection = GridSection()
    training: common.TrainingSection = common.TrainingSection()
    world: grid_experiment.WorldSection = grid_experiment.WorldSection()
    recognition: RecognitionSection = RecognitionSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    """One shape group: the networks of one size for one path (hashable)."""

    hidden: int
    horizon: int
    path: int  # position in `grid.paths`
    root_seed: int
    eval_every: int


def validate(cfg: Config) -> None:
    common.check_sweep(cfg.sweep)
    common.check_training(cfg.training)
    common.require_plain_training(cfg.training, "grid_world_recognition")
    g, w, r = cfg.grid, cfg.world, cfg.recognition
    common.check_sizes("grid.hidden", g.hidden)
    common.check_sizes("grid.train_logs", g.train_logs)
    require(g.horizon > 0, f"grid.horizon must be > 0, got {g.horizon}")
    for p in g.paths:
        require(
            p in grid_world.PATH_RUNS,
            f"grid.paths: unknown path {p!r} (known: {', '.join(grid_world.PATH_RUNS)})",
        )
    require(len(set(g.paths)) == len(g.paths), f"grid.paths has duplicates: {list(g.paths)}")
    require(len(g.paths) >= 2, f"grid.paths needs 2 paths or more, got {list(g.paths)}")
    paths = grid_experiment.check_world(w)
    longest = max(g.paths, key=lambda p: len(paths[p]))
    shortest = min(g.paths, key=lambda p: len(paths[p]))
    require(
        w.max_log_len >= len(paths[longest]),
        f"world.max_log_len ({w.max_log_len}) is shorter than the {longest} path "
        f"({len(paths[longest])} cells)",
    )
    require(
        g.horizon < len(paths[shortest]),
        f"grid.horizon ({g.horizon}) is not shorter than the {shortest} path "
        f"({len(paths[shortest])} cells)",
    )
    require(r.drives > 0, f"recognition.drives must be > 0, got {r.drives}")
    require(
        r.validation_drives > 0,
        f"recognition.validation_drives must be > 0, got {r.validation_drives}",
    )
    require(r.window > 0, f"recognition.window must be > 0, got {r.window}")
    require(
        r.baseline_window > 0,
        f"recognition.baseline_window must be > 0, got {r.baseline_window}",
    )


def configurations(cfg: Config) -> list[dict]:
    """The configurations in a fixed order; their index is the configuration id."""
    g = cfg.grid
    return [
        {"hidden": h, "train_logs": k, "path": p}
        for h, k, p in itertools.product(g.hidden, g.train_logs, g.paths)
    ]


def shared_prefix(a: np.ndarray, b: np.ndarray) -> int:
    """Cells two paths share from the start."""
    n = min(len(a), len(b))
    differ = np.nonzero(np.any(a[:n] != b[:n], axis=1))[0]
    return int(differ[0]) if len(differ) else n


def parting_cells(cfg: Config) -> np.ndarray:
    """Per path of `grid.paths`, the cells it shares from the start with the path most like
    it: the first path index its drives reach that no other path has there."""
    paths = grid_world.make_paths(grid_experiment.world_params(cfg.world))
    chosen = [paths[p] for p in cfg.grid.paths]
    return np.array(
        [
            max(shared_prefix(a, b) for j, b in enumerate(chosen) if j != i)
            for i, a in enumerate(chosen)
        ],
        np.int32,
    )


def make_data(cfg: Config):
    """Per seed its world and, per path of `grid.paths`, a pool of training logs and the
    held-out test and validation drives: `train_x [seeds, paths, logs, T, 7]`, `train_len`,
    `drive_x`, `drive_len`, `drive_index` (the path index at every step), `val_x`,
    `val_len`. A path's logs are drawn from its place in `grid_world.PATH_RUNS`, so they do
    not depend on which paths are chosen."""
    gp = grid_experiment.world_params(cfg.world)
    paths = grid_world.make_paths(gp)
    number = {name: i for i, name in enumerate(grid_world.PATH_RUNS)}
    r = cfg.recognition
    counts = {"train": max(cfg.grid.train_logs), "drive": r.drives, "val": r.validation_drives}
    n_runs = len(grid_world.PATH_RUNS)
    streams = {  # each set's key of a path, apart from every other's
        "train": lambda n: 2 * n,
        "drive": lambda n: 2 * n + 1,
        "val": lambda n: 2 * n_runs + n,
    }

    def one_seed(seed):
        key_world, key_logs = jax.random.split(common.data_key(cfg.sweep.root_seed, seed))
        world = grid_world.make_world(key_world, gp)
        data = {"world": world}
        for name, count in counts.items():
            per_path = []
            for p in cfg.grid.paths:
                stream = streams[name](number[p])
                keys = jax.random.split(jax.random.fold_in(key_logs, stream), count)
                per_path.append(
                    jax.vmap(
                        lambda k, cells=paths[p]: grid_world.teacher_log(
                            k, world, cells, gp, with_index=True
                        )
                    )(keys)
                )
            x, length, index = (jnp.stack(parts) for parts in zip(*per_path))
            data[f"{name}_x"], data[f"{name}_len"], data[f"{name}_index"] = x, length, index
        return data

    data = jax.jit(jax.vmap(one_seed))(jnp.arange(cfg.sweep.seeds))
    for name in counts:
        for i, p in enumerate(cfg.grid.paths):
            grid_experiment.check_complete(
                cfg.world,
                f"{p} {name}",
                data[f"{name}_index"][:, i],
                data[f"{name}_len"][:, i],
                len(paths[p]),
            )
    del data["train_index"], data["val_index"]  # only the test drives' parting is reported
    # Cut every log set after the longest log: the zero rows past it change no result.
    longest = int(max(np.max(data[f"{name}_len"]) for name in counts))
    for name in ("train_x", "drive_x", "drive_index", "val_x"):
        data[name] = data[name][:, :, :, :longest]
    return data


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    confs = configurations(cfg)
    groups = []
    for h, (p, path) in itertools.product(cfg.grid.hidden, enumerate(cfg.grid.paths)):
        records = [
            {
                "config_id": cid,
                "seed": seed,
                "train_logs": c["train_logs"],
                "lr": cfg.training.lr,
                "momentum": cfg.training.momentum,
            }
            for cid, c in enumerate(confs)
            if (c["hidden"], c["path"]) == (h, path)
            for seed in range(cfg.sweep.seeds)
        ]
        spec = GroupSpec(
            hidden=h,
            horizon=cfg.grid.horizon,
            path=p,
            root_seed=cfg.sweep.root_seed,
            eval_every=cfg.sweep.eval_every,
        )
        groups.append(
            Group(
                name=f"h{h}_{path}",
                static=spec,
                rows=table(records),
                cost_column="train_logs",
            )
        )
    return Plan(
        groups=tuple(groups),
        data=make_data(cfg),
        metric_names=METRICS,
        passes=cfg.sweep.passes,
        eval_every=cfg.sweep.eval_every,
        chunk_passes=cfg.sweep.chunk_passes,
        configurations=tuple(confs),
    )


def init(spec: GroupSpec, row, data):
    """Per-experiment training state: params, velocity and the pass counter."""
    return common.init_network(spec.root_seed, row, grid_world.N_IN, spec.hidden, spec.horizon)


def block(spec: GroupSpec, state, row, data, eval_index):
    """Train `eval_every` passes on the experiment's path, then evaluate. Returns `(state,
    metrics [len(METRICS)])`."""
    seed_data = jax.tree.map(lambda a: a[row["seed"]], data)
    train_x, train_len = seed_data["train_x"][spec.path], seed_data["train_len"][spec.path]
    params, velocity, losses = elman.train_passes(
        state["params"],
        state["velocity"],
        train_x,
        train_len,
        spec.eval_every,
        first_pass=state["passes"],
        n_logs=row["train_logs"],
        lr=row["lr"],
        momentum=row["momentum"],
        steps=jnp.max(data["train_len"][:, spec.path]) - 1,  # this path's longest log
    )
    state = {"params": params, "velocity": velocity, "passes": state["passes"] + spec.eval_every}
    drive_x, drive_len = seed_data["drive_x"], seed_data["drive_len"]  # [paths, drives, ...]
    totals = recognition_common.online_totals(
        params, drive_x.reshape(-1, *drive_x.shape[2:]), drive_len.reshape(-1)
    ).reshape(drive_len.shape)
    own = jnp.arange(drive_len.shape[0])[:, None] == spec.path
    values = jnp.stack(
        [
            grid_experiment.mean_offline_error(params, train_x, train_len, row["train_logs"]),
            grid_experiment.mean_offline_error(params, drive_x[spec.path], drive_len[spec.path]),
            jnp.where(own, totals, 0.0).sum() / jnp.where(own, drive_len, 0).sum(),
            jnp.where(own, 0.0, totals).sum() / jnp.where(own, 0, drive_len).sum(),
            losses.mean(),
        ]
    )
    return state, values


# --------------------------------------------------------------------------------------
# recognition of the held-out drives by each seed's bank (after training)
# --------------------------------------------------------------------------------------


def banks(cfg: Config, plan: Plan, states) -> dict[tuple[int, int], dict]:
    """Per `(hidden, train_logs)`, the banks of all seeds: params `[seeds, paths, ...]`."""
    out = {}
    for h, k in itertools.product(cfg.grid.hidden, cfg.grid.train_logs):
        per_path = []
        for group, state in zip(plan.groups, states):
            if group.static.hidden != h:
                continue
            rows = np.nonzero(group.rows["train_logs"] == k)[0]
            order = rows[np.argsort(group.rows["seed"][rows])]
            per_path.append(jax.tree.map(lambda a, o=order: np.asarray(a)[o], state["params"]))
        out[(h, k)] = jax.tree.map(lambda *a: np.stack(a, axis=1), *per_path)
    return out


def parting_steps(drive_index, drive_len, cells) -> np.ndarray:
    """Per drive `[..., paths, drives]`, the first step on a cell past the prefix its path
    shares with another (`cells [paths]`)."""
    steps = np.arange(drive_index.shape[-1])
    off = (drive_index >= cells[:, None, None]) & (steps < drive_len[..., None])
    return np.where(off.any(-1), off.argmax(-1), drive_len).astype(np.int32)


def finish(cfg: Config, plan: Plan, states, out: Path) -> None:
    """Recognise every held-out drive with each seed's bank and with the baseline; write
    `recognition.npz`, `recognition.json` and `recognition.md` into `out`."""
    data = plan.data
    drive_len = np.asarray(data["drive_len"])
    cells = parting_cells(cfg)
    parting = parting_steps(np.asarray(data["drive_index"]), drive_len, cells)
    configured = banks(cfg, plan, states)
    recognition_common.analyse(
        out,
        [({"hidden": h, "train_logs": k}, bank) for (h, k), bank in configured.items()],
        {k: data[k] for k in recognition_common.INPUTS},
        True,
        drive_len,
        parting,
        cfg.grid.paths,
        cfg.recognition.window,
        cfg.recognition.baseline_window,
        [k for _, k in configured],
        {"parting_cells": cells},
    )
