"""The grid-world anticipation sweep (protocol §3): horizon x hidden x training logs,
many seeds, faithful online training, evaluation every `eval_every` passes.

Each seed draws its world and its logs once; every configuration of that seed trains
on the same data (its training logs are the first `train_logs` of one pool, so the
1-log set is inside the 10-log set) [ours], so configurations are compared on paired
data. Network initialisation and evaluation
noise come from `fold_in(fold_in(root, config_id), seed)`.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.algorithms import metrics
from jaxloc.envs import grid_world
from jaxloc.experiments import common
from jaxloc.models import elman
from jaxloc.runtime import runs
from jaxloc.runtime.config import ConfigError, require
from jaxloc.runtime.plan import Group, Plan, table
from jaxloc.tasks import grid_path

METRICS = (
    "train",
    "test",
    "overlapping",
    "different",
    "control_distance",
    "control_completion",
    "train_loss",
)
EXTRA_FILES: tuple[str, ...] = ()
finish = None  # writes nothing besides the common result files
EVAL_SETS = ("test", "overlapping", "different")


@dataclasses.dataclass(frozen=True)
class GridSection:
    horizons: tuple[int, ...] = (1, 10)
    hidden: tuple[int, ...] = (20, 40, 80)
    train_logs: tuple[int, ...] = (1, 10, 100)


@dataclasses.dataclass(frozen=True)
class WorldSection:
    size: int = 32
    max_log_len: int = 200
    blur_sigma: float = 2.0
    move_prob: float = 0.95
    sensor_noise: float = 0.05
    command_chosen: str = "before_sensing"  # [ours]; or "after_sensing" (protocol §3)
    contrast: str = "equalize"  # [ours: calibrated]; or "stretch" (protocol §3)
    original_path: str = "spiral"  # [ours]; or "varied_turns" (grid_world.ORIGINAL_PATHS)
    progress: str = "band"  # protocol §3; or "on_path", the path cells stood on only


@dataclasses.dataclass(frozen=True)
class EvalSection:
    test_logs: int = 10
    overlapping_logs: int = 10
    different_logs: int = 10
    control_attempts: int = 100
    control_max_steps: int = 180
    control_lookahead: int = 1


@dataclasses.dataclass(frozen=True)
class Config:
    sweep: common.SweepSection = common.SweepSection()
    grid: GridSection = GridSection()
    training: common.TrainingSection = common.TrainingSection()
    world: WorldSection = WorldSection()
    eval: EvalSection = EvalSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    """Static description of one shape group (hashable: it keys the compiled program)."""

    hidden: int
    horizon: int
    world: grid_world.GridWorldParams
    eval: EvalSection
    root_seed: int
    eval_every: int
    derivative_offset: float = 0.0
    bias_init: str = "zero"


def world_params(w: WorldSection) -> grid_world.GridWorldParams:
    return grid_world.GridWorldParams(
        size=w.size,
        max_log_len=w.max_log_len,
        blur_sigma=w.blur_sigma,
        move_prob=w.move_prob,
        sensor_noise=w.sensor_noise,
        command_chosen=w.command_chosen,
        contrast=w.contrast,
        original_path=w.original_path,
        progress=w.progress,
    )


def validate(cfg: Config) -> None:
    common.check_sweep(cfg.sweep)
    common.check_training(cfg.training)
    g, w, e = cfg.grid, cfg.world, cfg.eval
    for name in ("horizons", "hidden", "train_logs"):
        common.check_sizes(f"grid.{name}", getattr(g, name))
    paths = check_world(w)
    logged = ("original", "overlapping", "different")  # the others are only pictured
    shortest = min(logged, key=lambda name: len(paths[name]))
    require(
        w.max_log_len >= len(paths["original"]),
        f"world.max_log_len ({w.max_log_len}) is shorter than the original path "
        f"({len(paths['original'])} cells)",
    )
    require(
        max(g.horizons) < len(paths[shortest]),
        f"grid.horizons: a horizon of {max(g.horizons)} is longer than the shortest "
        f"logs (the {shortest} path: {len(paths[shortest])} cells)",
    )
    for name in (
        "test_logs",
        "overlapping_logs",
        "different_logs",
        "control_attempts",
        "control_max_steps",
        "control_lookahead",
    ):
        require(getattr(e, name) > 0, f"eval.{name} must be > 0, got {getattr(e, name)}")
    require(
        e.control_lookahead <= min(g.horizons),
        f"eval.control_lookahead ({e.control_lookahead}) exceeds the smallest horizon "
        f"({min(g.horizons)})",
    )


def check_world(w: WorldSection) -> dict[str, np.ndarray]:
    """Check the `[world]` section; returns the paths it lays out."""
    require(w.size >= 2, f"world.size must be >= 2, got {w.size}")
    require(w.blur_sigma > 0, f"world.blur_sigma must be > 0, got {w.blur_sigma}")
    require(0 < w.move_prob <= 1, f"world.move_prob must be in (0, 1], got {w.move_prob}")
    require(w.sensor_noise >= 0, f"world.sensor_noise must be >= 0, got {w.sensor_noise}")
    require(
        w.command_chosen in grid_world.COMMAND_CHOICES,
        f"world.command_chosen must be one of {', '.join(grid_world.COMMAND_CHOICES)}, "
        f"got {w.command_chosen!r}",
    )
    require(
        w.contrast in grid_world.CONTRASTS,
        f"world.contrast must be one of {', '.join(grid_world.CONTRASTS)}, got {w.contrast!r}",
    )
    require(
        w.progress in grid_world.PROGRESS_RULES,
        f"world.progress must be one of {', '.join(grid_world.PROGRESS_RULES)}, got {w.progress!r}",
    )
    require(
        w.original_path in grid_world.ORIGINAL_PATHS,
        f"world.original_path must be one of {', '.join(grid_world.ORIGINAL_PATHS)}, "
        f"got {w.original_path!r}",
    )
    try:
        return grid_world.make_paths(world_params(w))
    except ValueError as err:
        raise ConfigError(f"world.size {w.size}: {err}") from None


def configurations(cfg: Config) -> list[dict]:
    """The configurations in a fixed order; their index is the configuration id."""
    return [
        {"horizon": n, "hidden": h, "train_logs": k}
        for n, h, k in itertools.product(cfg.grid.horizons, cfg.grid.hidden, cfg.grid.train_logs)
    ]


def make_data(cfg: Config):
    """Per-seed worlds and logs, stacked over seeds: a dict of `[seeds, ...]` arrays
    (`world`; per log set `_x`, `_len` and `_index`, the path index at every step)."""
    gp = world_params(cfg.world)
    paths = grid_world.make_paths(gp)
    counts = {
        "train": max(cfg.grid.train_logs),
        "test": cfg.eval.test_logs,
        "overlapping": cfg.eval.overlapping_logs,
        "different": cfg.eval.different_logs,
    }
    path_of = {
        "train": "original",
        "test": "original",
        "overlapping": "overlapping",
        "different": "different",
    }

    def one_seed(seed):
        key_world, key_logs = jax.random.split(common.data_key(cfg.sweep.root_seed, seed))
        world = grid_world.make_world(key_world, gp)
        data = {"world": world}
        for i, (name, count) in enumerate(counts.items()):
            keys = jax.random.split(jax.random.fold_in(key_logs, i), count)
            path = paths[path_of[name]]
            x, length, index = jax.vmap(
                lambda k, p=path: grid_world.teacher_log(k, world, p, gp, with_index=True)
            )(keys)
            data[f"{name}_x"], data[f"{name}_len"], data[f"{name}_index"] = x, length, index
        return data

    data = jax.jit(jax.vmap(one_seed))(jnp.arange(cfg.sweep.seeds))
    for name, path in path_of.items():
        check_complete(
            cfg.world, name, data[f"{name}_index"], data[f"{name}_len"], len(paths[path])
        )
    return data


def check_complete(w: WorldSection, name: str, index, length, path_cells: int) -> None:
    """Refuse teacher logs that `max_log_len` cut before the end of their path: a log
    ends at the path's last cell (`index` there is `path_cells - 1`)."""
    index, length = np.asarray(index), np.asarray(length)
    last = np.take_along_axis(index, np.maximum(length - 1, 0)[..., None], axis=-1)[..., 0]
    cut = int((last != path_cells - 1).sum())
    require(
        cut == 0,
        f"world.max_log_len ({w.max_log_len}) cuts {cut} of {last.size} "
        f"{name} logs before the end of their path (world.move_prob {w.move_prob}); "
        "raise it",
    )


def trim_logs(data):
    """`data` with each log set cut after its longest log. The rows past it are zero and
    change no result, but the evaluation would run the networks over them (the
    overlapping and different paths are about 90 cells, half of `max_log_len`)."""
    trimmed = dict(data)
    for name in ("train", *EVAL_SETS):
        longest = int(np.max(data[f"{name}_len"]))
        for field in ("x", "index"):
            trimmed[f"{name}_{field}"] = data[f"{name}_{field}"][:, :, :longest]
    return trimmed


def group_records(cfg: Config) -> list[tuple[tuple[int, int], list[dict]]]:
    """Shape groups in plan order: `((horizon, hidden), one record per experiment)`."""
    confs = configurations(cfg)
    return [
        (
            (n, h),
            [
                {
                    "config_id": cid,
                    "seed": seed,
                    "train_logs": c["train_logs"],
                    "lr": cfg.training.lr,
                    "momentum": cfg.training.momentum,
                }
                for cid, c in enumerate(confs)
                if (c["horizon"], c["hidden"]) == (n, h)
                for seed in range(cfg.sweep.seeds)
            ],
        )
        for n, h in itertools.product(cfg.grid.horizons, cfg.grid.hidden)
    ]


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    gp = world_params(cfg.world)
    groups = []
    for (n, h), records in group_records(cfg):
        spec = GroupSpec(
            hidden=h,
            horizon=n,
            world=gp,
            eval=cfg.eval,
            root_seed=cfg.sweep.root_seed,
            eval_every=cfg.sweep.eval_every,
            derivative_offset=cfg.training.derivative_offset,
            bias_init=cfg.training.bias_init,
        )
        groups.append(
            Group(name=f"n{n}_h{h}", static=spec, rows=table(records), cost_column="train_logs")
        )
    return Plan(
        groups=tuple(groups),
        data=trim_logs(make_data(cfg)),
        metric_names=METRICS,
        passes=cfg.sweep.passes,
        eval_every=cfg.sweep.eval_every,
        chunk_passes=cfg.sweep.chunk_passes,
        configurations=tuple(configurations(cfg)),
    )


def check_finished_run(folder: Path) -> Config:
    """The configuration of the finished grid-world run in `folder` (`ConfigError` naming
    the command that makes it when there is none)."""
    return runs.finished_run_config(folder, "grid_world", Config)


def trained_networks(folder: Path) -> tuple[Config, list[dict]]:
    """The final networks of a finished grid-world run, from its newest checkpoint.

    Returns `(config, groups)`: per shape group `{"horizon", "hidden", "config_id" [n],
    "seed" [n], "params": {name: [n, ...]}}` in plan order.
    """
    cfg = check_finished_run(folder)
    states = runs.final_states(folder, cfg.sweep.passes, cfg.sweep.chunk_passes)
    groups = []
    for ((n, h), records), state in zip(group_records(cfg), states):
        params = {k: np.asarray(v) for k, v in state["params"].items()}
        if params["w_in"].shape != (len(records), grid_world.N_IN, h):
            raise ConfigError(f"checkpoint in {folder} does not match its config.json")
        groups.append(
            {
                "horizon": n,
                "hidden": h,
                "params": params,
                "config_id": np.array([r["config_id"] for r in records], np.int32),
                "seed": np.array([r["seed"] for r in records], np.int32),
            }
        )
    return cfg, groups


def init(spec: GroupSpec, row, data):
    """Per-experiment training state: params, velocity and the pass counter."""
    return common.init_network(
        spec.root_seed, row, grid_world.N_IN, spec.hidden, spec.horizon, spec.bias_init
    )


def mean_offline_error(params, x, length, count=None, block=10):
    """Mean over logs `x [L, T, d]` of each log's mean offline error; with `count` (traced)
    over the first `count` logs only (`mean_over_logs`)."""

    def one(x_log, n):
        preds, _ = elman.predict_log(params, x_log, n)
        return metrics.masked_mean(metrics.offline_prediction_error(preds, x_log, n), n)

    return mean_over_logs(one, x, length, count, block)


def mean_over_logs(per_log, x, length, count=None, block=10):
    """Mean of `per_log(x_log, n)` over logs `x [L, T, d]`; with `count` (traced) over the
    first `count` logs only, `block` logs at a time, at a cost that grows with `count`,
    not `L`."""
    if count is None:
        return jax.vmap(per_log)(x, length).mean()
    block = min(block, x.shape[0])
    extra = -x.shape[0] % block  # whole blocks: a dynamic slice never runs off the end
    if extra:
        x = jnp.pad(x, ((0, extra), (0, 0), (0, 0)))
        length = jnp.pad(length, (0, extra))

    def add_block(b, total):
        first = b * block
        errors = jax.vmap(per_log)(
            jax.lax.dynamic_slice_in_dim(x, first, block),
            jax.lax.dynamic_slice_in_dim(length, first, block),
        )
        counted = first + jnp.arange(block) < count
        return total + jnp.sum(jnp.where(counted, errors, 0.0))

    total = jax.lax.fori_loop(0, (count + block - 1) // block, add_block, jnp.float32(0.0))
    return total / count


def longest_log(data):
    """The longest of all seeds' training logs: one trip count for a whole batch of
    experiments (`elman.train_pass(steps=)`)."""
    return jnp.max(data["train_len"])


def train(spec: GroupSpec, state, row, seed_data, data):
    """`eval_every` passes of faithful training (cycling through the experiment's
    training logs). Returns `(state, losses [eval_every])`."""
    params, velocity, losses = elman.train_passes(
        state["params"],
        state["velocity"],
        seed_data["train_x"],
        seed_data["train_len"],
        spec.eval_every,
        first_pass=state["passes"],
        n_logs=row["train_logs"],
        derivative_offset=spec.derivative_offset,
        lr=row["lr"],
        momentum=row["momentum"],
        steps=longest_log(data) - 1,
    )
    return {
        "params": params,
        "velocity": velocity,
        "passes": state["passes"] + spec.eval_every,
    }, losses


def offline_errors(params, row, seed_data) -> list:
    """Mean offline error on the experiment's training logs and on each of `EVAL_SETS`."""
    errors = [
        mean_offline_error(params, seed_data["train_x"], seed_data["train_len"], row["train_logs"])
    ]
    return errors + [
        mean_offline_error(params, seed_data[f"{s}_x"], seed_data[f"{s}_len"]) for s in EVAL_SETS
    ]


def control_scores(spec: GroupSpec, params, row, seed_data, eval_index):
    """Predictive control along the original path: `(mean distance, completion)`, with
    noise of its own for every evaluation."""
    key = common.experiment_key(spec.root_seed, row["config_id"], row["seed"])
    path = grid_world.make_paths(spec.world)["original"]
    return grid_path.control_scores(
        jax.random.fold_in(key, 1 + eval_index),
        params,
        seed_data["world"],
        path,
        spec.world,
        spec.eval.control_attempts,
        spec.eval.control_lookahead,
        spec.eval.control_max_steps,
    )


def seed_data_of(row, data):
    """The experiment's own seed's world and logs, from the plan's data stacked over seeds."""
    return jax.tree.map(lambda a: a[row["seed"]], data)


def block(spec: GroupSpec, state, row, data, eval_index):
    """Train `eval_every` passes, then evaluate. Returns `(state, metrics [len(METRICS)])`."""
    seed_data = seed_data_of(row, data)
    state, losses = train(spec, state, row, seed_data, data)
    errors = offline_errors(state["params"], row, seed_data)
    distance, completion = control_scores(spec, state["params"], row, seed_data, eval_index)
    values = jnp.stack(
        errors + [distance.astype(jnp.float32), completion.astype(jnp.float32), losses.mean()]
    )
    return state, values
