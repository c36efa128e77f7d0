"""Which path am I on? Grid-world recognition by a bank of anticipation networks.

Per seed, one network per path trains on that path's teacher logs in the seed's world
(every network of every seed and path in one program: the path is one more group of the
batch, each group looping to its own path's longest log). Each evaluation scores every
network's offline error on its own path and its online error on held-out drives of its
own and of the other paths. After training, `finish` runs every held-out drive through
each seed's bank (`jaxloc.recognition.recognize`) and through the nearest-window baseline,
and writes `recognition.npz`, `recognition.json` and `recognition.md`.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc import elman, metrics, recognition, results
from jaxloc.config import require
from jaxloc.envs import grid_world
from jaxloc.experiments import common
from jaxloc.experiments import grid_world as grid_experiment

METRICS = ("train", "held_out", "online_own", "online_others", "train_loss")
EXTRA_FILES = ("recognition.npz", "recognition.json", "recognition.md")  # by `finish`
LAG_TARGET = 10  # steps after the paths part: the target for telling overlapping apart
# Windows whose end accuracy and lag `finish` also reports, beside the configured window.
WINDOW_SCAN = (1, 3, 10, 30, 100, 200)


@dataclasses.dataclass(frozen=True)
class GridSection:
    horizon: int = 10
    hidden: tuple[int, ...] = (80,)
    train_logs: tuple[int, ...] = (10,)
    paths: tuple[str, ...] = tuple(grid_world.PATH_RUNS)


@dataclasses.dataclass(frozen=True)
class RecognitionSection:
    drives: int = 10  # held-out drives per path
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
    held-out drives: `train_x [seeds, paths, logs, T, 7]`, `train_len`, `drive_x`,
    `drive_len`, `drive_index` (the path index at every step). A path's logs are drawn from
    its place in `grid_world.PATH_RUNS`, so they do not depend on which paths are chosen."""
    gp = grid_experiment.world_params(cfg.world)
    paths = grid_world.make_paths(gp)
    number = {name: i for i, name in enumerate(grid_world.PATH_RUNS)}
    counts = {"train": max(cfg.grid.train_logs), "drive": cfg.recognition.drives}

    def one_seed(seed):
        key_world, key_logs = jax.random.split(common.data_key(cfg.sweep.root_seed, seed))
        world = grid_world.make_world(key_world, gp)
        data = {"world": world}
        for s, (name, count) in enumerate(counts.items()):
            per_path = []
            for p in cfg.grid.paths:
                keys = jax.random.split(jax.random.fold_in(key_logs, 2 * number[p] + s), count)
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
    del data["train_index"]  # only the drives' positions are needed (the parting steps)
    # Cut every log set after the longest log: the zero rows past it change no result.
    longest = int(max(np.max(data["train_len"]), np.max(data["drive_len"])))
    for name in ("train_x", "drive_x", "drive_index"):
        data[name] = data[name][:, :, :, :longest]
    return data


def make_plan(cfg: Config) -> common.Plan:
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
            common.Group(
                name=f"h{h}_{path}",
                static=spec,
                rows=common.table(records),
                cost_column="train_logs",
            )
        )
    return common.Plan(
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


def online_totals(params, x, length):
    """Online error of one network summed over each drive of `x [L, T, d]`: `[L]`."""

    def one(x_log, n):
        preds, _ = elman.predict_log(params, x_log, n)
        return metrics.online_prediction_error(preds, x_log, n).sum()

    return jax.vmap(one)(x, length)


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
    totals = online_totals(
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


def banks(cfg: Config, plan: common.Plan, states) -> dict[tuple[int, int], dict]:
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


def recognize_seed(bank, seed_data, train_logs: int, window: int, baseline_window: int):
    """Bank and baseline recognition of one seed's drives `[paths, drives]`: winners and
    margins `[paths, drives, T]`, the bank's scores along each path's first drive, and per
    window of `WINDOW_SCAN` the bank's winner at each drive's end and its lead step."""
    drive_x, drive_len = seed_data["drive_x"], seed_data["drive_len"]
    n_paths, n_drives = drive_len.shape
    flat_x = drive_x.reshape(-1, *drive_x.shape[2:])
    flat_len = drive_len.reshape(-1)
    truth = jnp.repeat(jnp.arange(n_paths), n_drives)

    errors = jax.lax.map(lambda a: recognition.online_errors(bank, *a), (flat_x, flat_len))
    n = flat_len[:, None, None]  # [P*D, K, T] below

    def recognised(w):
        scores = recognition.window_means(errors, n, w)
        return scores, jax.vmap(recognition.winner_and_margin)(scores, flat_len)

    scores, (winner, margin) = recognised(window)
    scan_end, scan_lead = [], []
    for w in WINDOW_SCAN:
        _, (winner_w, _) = recognised(w)
        scan_end.append(winner_w[jnp.arange(winner_w.shape[0]), flat_len - 1])
        scan_lead.append(jax.vmap(recognition.lead_step)(winner_w, flat_len, truth))
    ref_x = seed_data["train_x"][:, :train_logs]
    ref_len = seed_data["train_len"][:, :train_logs]
    ref_label = jnp.repeat(jnp.arange(n_paths), train_logs)
    ref_x, ref_len = ref_x.reshape(-1, *ref_x.shape[2:]), ref_len.reshape(-1)

    def baseline(x, n):
        s = recognition.nearest_window_scores(
            ref_x, ref_len, ref_label, n_paths, x, baseline_window
        )
        return recognition.winner_and_margin(s, n)

    base_winner, base_margin = jax.lax.map(lambda a: baseline(*a), (flat_x, flat_len))
    shape = drive_len.shape
    return {
        "winner": winner.reshape(*shape, -1),
        "margin": margin.reshape(*shape, -1),
        "baseline_winner": base_winner.reshape(*shape, -1),
        "baseline_margin": base_margin.reshape(*shape, -1),
        "trace": scores.reshape(*shape, *scores.shape[1:])[:, 0],  # [paths, K, T]
        "scan_end_winner": jnp.stack(scan_end).reshape(len(WINDOW_SCAN), *shape),
        "scan_lead_step": jnp.stack(scan_lead).reshape(len(WINDOW_SCAN), *shape),
    }


def parting_steps(drive_index, drive_len, cells) -> np.ndarray:
    """Per drive `[..., paths, drives]`, the first step on a cell past the prefix its path
    shares with another (`cells [paths]`)."""
    steps = np.arange(drive_index.shape[-1])
    off = (drive_index >= cells[:, None, None]) & (steps < drive_len[..., None])
    return np.where(off.any(-1), off.argmax(-1), drive_len).astype(np.int32)


def lead_steps(winner, drive_len) -> np.ndarray:
    """`recognition.lead_step` of every drive `[..., paths, drives]`; the truth is the path."""
    truth = np.arange(winner.shape[-3])[:, None]
    lead = jax.vmap(recognition.lead_step)(
        jnp.asarray(winner.reshape(-1, winner.shape[-1])),
        jnp.asarray(drive_len.reshape(-1)),
        jnp.asarray(np.broadcast_to(truth, drive_len.shape).reshape(-1)),
    )
    return np.asarray(lead).reshape(drive_len.shape)


def end_winner(winner, drive_len) -> np.ndarray:
    """The winner at each drive's last step."""
    return np.take_along_axis(winner, (drive_len - 1)[..., None], axis=-1)[..., 0]


def accuracy_by_step(winner, drive_len) -> np.ndarray:
    """Fraction of the drives still running at each step whose winner is right: `[T]`,
    NaN where none runs."""
    truth = np.arange(winner.shape[-3])[:, None, None]
    running = np.arange(winner.shape[-1]) < drive_len[..., None]
    right = (winner == truth) & running
    axes = tuple(range(winner.ndim - 1))
    count = running.sum(axes)
    return np.where(count > 0, right.sum(axes) / np.maximum(count, 1), np.nan)


def method_summary(winner, drive_len, parting, paths: tuple[str, ...]) -> dict:
    """End accuracy (per seed and per path), confusion at the end, and the lead lag."""
    n_paths = len(paths)
    truth = np.arange(n_paths)[:, None]
    ends = end_winner(winner, drive_len)  # [seeds, paths, drives]
    right = ends == truth
    lag = lead_steps(winner, drive_len) - parting
    kept = lead_steps(winner, drive_len) < drive_len  # right at the end
    confusion = np.zeros((n_paths, n_paths), np.int64)
    for p in range(n_paths):
        confusion[p] = np.bincount(ends[:, p].ravel(), minlength=n_paths)
    lag = np.where(kept, lag, np.inf)  # never: the last step's winner is wrong
    median_lag = np.median(lag, axis=-1)  # [seeds, paths]
    return {
        "end_accuracy": float(right.mean()),
        "end_accuracy_per_seed": [float(v) for v in right.mean(axis=(1, 2))],
        "end_accuracy_by_path": {p: float(right[:, i].mean()) for i, p in enumerate(paths)},
        "confusion": confusion.tolist(),
        "lag": {
            p: {
                "median": finite_or_none(np.median(lag[:, i])),
                "drives_within_target": float((lag[:, i] <= LAG_TARGET).mean()),
                "seeds_median_within_target": int((median_lag[:, i] <= LAG_TARGET).sum()),
            }
            for i, p in enumerate(paths)
        },
    }


def window_scan(found: dict, drive_len, parting, paths: tuple[str, ...]) -> list[dict]:
    """The bank's end accuracy and median lag per path for each window of `WINDOW_SCAN`."""
    truth = np.arange(len(paths))[:, None]
    out = []
    by_window = (np.moveaxis(found[k], 1, 0) for k in ("scan_end_winner", "scan_lead_step"))
    for w, ends, lead in zip(WINDOW_SCAN, *by_window):  # [seeds, paths, drives] each
        lag = np.where(lead < drive_len, lead - parting, np.inf)
        out.append(
            {
                "window": w,
                "end_accuracy": float((ends == truth).mean()),
                "median_lag": {
                    p: finite_or_none(np.median(lag[:, i])) for i, p in enumerate(paths)
                },
            }
        )
    return out


def finish(cfg: Config, plan: common.Plan, states, out: Path) -> None:
    """Recognise every held-out drive with each seed's bank and with the baseline; write
    `recognition.npz`, `recognition.json` and `recognition.md` into `out`."""
    data = plan.data
    window, baseline_window = cfg.recognition.window, cfg.recognition.baseline_window
    cells = parting_cells(cfg)
    drive_len, drive_index = np.asarray(data["drive_len"]), np.asarray(data["drive_index"])
    parting = parting_steps(drive_index, drive_len, cells)
    seed_inputs = {k: data[k] for k in ("drive_x", "drive_len", "train_x", "train_len")}
    arrays = {
        "paths": np.array(cfg.grid.paths),
        "parting_cells": cells,
        "drive_len": drive_len,
        "parting_step": parting,
        "window": np.array(window),
        "baseline_window": np.array(baseline_window),
        "window_scan": np.array(WINDOW_SCAN),
        "running_by_step": (np.arange(drive_index.shape[-1]) < drive_len[..., None]).sum((0, 1, 2)),
    }
    summary = {
        "paths": list(cfg.grid.paths),
        "window": window,
        "baseline_window": baseline_window,
        "lag_target": LAG_TARGET,
    }
    summary["configurations"] = []
    per_conf = {}
    for (h, k), bank in banks(cfg, plan, states).items():
        run = jax.jit(jax.vmap(lambda b, d, k=k: recognize_seed(b, d, k, window, baseline_window)))
        found = {name: np.asarray(v) for name, v in run(bank, seed_inputs).items()}
        for name, v in found.items():
            per_conf.setdefault(name, []).append(v)
        per_conf.setdefault("lead_step", []).append(lead_steps(found["winner"], drive_len))
        per_conf.setdefault("baseline_lead_step", []).append(
            lead_steps(found["baseline_winner"], drive_len)
        )
        per_conf.setdefault("accuracy_by_step", []).append(
            accuracy_by_step(found["winner"], drive_len)
        )
        per_conf.setdefault("baseline_accuracy_by_step", []).append(
            accuracy_by_step(found["baseline_winner"], drive_len)
        )
        summary["configurations"].append(
            {
                "hidden": h,
                "train_logs": k,
                "by_window": window_scan(found, drive_len, parting, cfg.grid.paths),
                "bank": method_summary(found["winner"], drive_len, parting, cfg.grid.paths),
                "baseline": method_summary(
                    found["baseline_winner"], drive_len, parting, cfg.grid.paths
                ),
            }
        )
    arrays.update({name: np.stack(v) for name, v in per_conf.items()})
    arrays["trace"] = arrays["trace"][:, 0]  # seed 0: [configs, paths, K, T]
    arrays["config_hidden"] = np.array([c["hidden"] for c in summary["configurations"]])
    arrays["config_train_logs"] = np.array([c["train_logs"] for c in summary["configurations"]])
    for name in ("winner", "baseline_winner"):
        arrays[name] = arrays[name].astype(np.int8)
    for name in ("accuracy_by_step", "baseline_accuracy_by_step"):
        arrays[name] = arrays[name].astype(np.float32)
    results.atomic_write_npz(out / "recognition.npz", **arrays)
    results.atomic_write_json(out / "recognition.json", summary)
    results.atomic_write_bytes(out / "recognition.md", markdown(summary).encode())


def markdown(summary: dict) -> str:
    """`recognition.json` as tables: end accuracy, confusion, and the lead lag."""
    paths = summary["paths"]
    lines = [
        "# Recognition of the path by a bank of networks",
        "",
        f"Online error over the last {summary['window']} steps; baseline: nearest "
        f"{summary['baseline_window']}-step window of the training logs. Lag: the step from "
        "which the right path wins to the end, minus the first step past the prefix the "
        f"drive's path shares with another; within target: at most {summary['lag_target']} steps.",
    ]
    for c in summary["configurations"]:
        lines += ["", f"## {c['hidden']} hidden, {c['train_logs']} training logs", ""]
        lines += ["| | bank | baseline |", "|---|---|---|"]
        for name, key in (("end accuracy", "end_accuracy"),):
            lines.append(f"| {name} | {c['bank'][key]:.3f} | {c['baseline'][key]:.3f} |")
        seeds_bank = c["bank"]["end_accuracy_per_seed"]
        seeds_base = c["baseline"]["end_accuracy_per_seed"]
        lines.append(f"| lowest seed | {min(seeds_bank):.3f} | {min(seeds_base):.3f} |")
        lines += [
            "",
            "| path | end accuracy (bank / baseline) | median lag (bank / baseline) "
            "| drives within target | seeds whose median lag is within target |",
            "|---|---|---|---|---|",
        ]
        for p in paths:
            b, n = c["bank"], c["baseline"]
            lines.append(
                f"| {p} | {b['end_accuracy_by_path'][p]:.3f} / "
                f"{n['end_accuracy_by_path'][p]:.3f} | {lag_text(b['lag'][p]['median'])} / "
                f"{lag_text(n['lag'][p]['median'])} | {b['lag'][p]['drives_within_target']:.2f} / "
                f"{n['lag'][p]['drives_within_target']:.2f} | "
                f"{b['lag'][p]['seeds_median_within_target']} / "
                f"{n['lag'][p]['seeds_median_within_target']} of {len(seeds_bank)} |"
            )
        lines += [
            "",
            "The bank with other windows: end accuracy, and median lag per path:",
            "",
            "| window | end accuracy | " + " | ".join(paths) + " |",
            "|---" * (len(paths) + 2) + "|",
        ]
        for row in c["by_window"]:
            lags = " | ".join(lag_text(row["median_lag"][p]) for p in paths)
            lines.append(f"| {row['window']} | {row['end_accuracy']:.3f} | {lags} |")
        lines += ["", "Confusion of the bank at the end of the drives (rows: true path):", ""]
        lines += ["| | " + " | ".join(paths) + " |", "|---" * (len(paths) + 1) + "|"]
        for p, row in zip(paths, c["bank"]["confusion"]):
            lines.append(f"| {p} | " + " | ".join(str(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def finite_or_none(value) -> float | None:
    """A lag for JSON: None stands for never."""
    return float(value) if np.isfinite(value) else None


def lag_text(value: float | None) -> str:
    return "never" if value is None else f"{value:+.0f}"
