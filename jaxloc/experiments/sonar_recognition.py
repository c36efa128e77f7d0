"""Which route am I on? Sonar recognition by a bank of anticipation networks.

The sonar sweep's data (protocol §4): one teacher drive of each route from the nominal
start, and the autoencoder trained on the training drive's readings, which codes the
readings of every route. Per seed, one network per route trains on that route's drive
(every network of every seed and route in one program, one group per route). Each route
is then driven again by the teacher from `drives.starts` perturbed starts around its
start (as the sonar sweep's control starts are drawn), the test drives, and from
`drives.validation_starts` others, on which the bank's score is chosen; every drive runs
through each seed's bank and the test drives through the nearest-window baseline
(`recognition_common`).
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.envs import hospital, sonar
from jaxloc.experiments import common, recognition_common
from jaxloc.experiments import sonar as sonar_experiment
from jaxloc.models import autoencoder, elman
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Group, Plan, table

METRICS = ("train", "online_own", "online_others", "train_loss")
EXTRA_FILES = recognition_common.EXTRA_FILES  # written by `finish`
WINDOW_SCAN = (1, 10, 30, 100, 300, 600)  # reported beside the configured window


@dataclasses.dataclass(frozen=True)
class GridSection:
    horizon: int = 80
    hidden: tuple[int, ...] = (80,)
    routes: tuple[str, ...] = sonar_experiment.ROUTES


@dataclasses.dataclass(frozen=True)
class DriveSection:
    """The held-out drives: the teacher from perturbed starts around each route's start,
    drawn as `sonar`'s `[control]` draws them."""

    starts: int = 30  # test drives per route
    validation_starts: int = 30  # [ours] drives per route the bank's score is chosen on
    heading_deg: float = 4.0
    forward: float = 2.0
    back: float = 0.5
    sideways: float = 0.1


@dataclasses.dataclass(frozen=True)
class RecognitionSection:
    window: int = 600  # [ours] the whole drive so far (`robot.max_log_len`)
    baseline_window: int = 10  # [ours]
    part_radius: float = 0.5  # [ours] m from every other route: a drive has left them


@dataclasses.dataclass(frozen=True)
class Config:
    sweep: common.SweepSection = common.SweepSection(seeds=10, eval_every=500, chunk_passes=2000)
    grid: GridSection = GridSection()
    training: common.TrainingSection = common.TrainingSection()
    abstraction: sonar_experiment.AbstractionSection = sonar_experiment.AbstractionSection()
    world: sonar_experiment.WorldSection = sonar_experiment.WorldSection()
    robot: sonar_experiment.RobotSection = sonar_experiment.RobotSection()
    drives: DriveSection = DriveSection()
    recognition: RecognitionSection = RecognitionSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    """The networks of one size for one route (hashable)."""

    n_in: int
    hidden: int
    horizon: int
    route: int  # position in `grid.routes`
    root_seed: int
    eval_every: int


def sonar_config(cfg: Config) -> sonar_experiment.Config:
    """The sonar sweep's configuration with this one's data: the same drives and
    autoencoder as a sonar run of the same sections."""
    return sonar_experiment.Config(
        sweep=cfg.sweep,
        grid=sonar_experiment.GridSection(horizons=(cfg.grid.horizon,), hidden=cfg.grid.hidden),
        training=cfg.training,
        abstraction=cfg.abstraction,
        world=cfg.world,
        robot=cfg.robot,
        # No control runs here; a lookahead the horizon allows passes the sonar checks.
        control=sonar_experiment.ControlSection(lookahead=cfg.grid.horizon),
    )


def validate(cfg: Config) -> None:
    sonar_experiment.validate(sonar_config(cfg))
    g, d, r = cfg.grid, cfg.drives, cfg.recognition
    routes = sonar_experiment.ROUTES
    for name in g.routes:
        require(name in routes, f"grid.routes: unknown route {name!r} (known: {', '.join(routes)})")
    require(len(set(g.routes)) == len(g.routes), f"grid.routes has duplicates: {list(g.routes)}")
    require(len(g.routes) >= 2, f"grid.routes needs 2 routes or more, got {list(g.routes)}")
    require(d.starts > 0, f"drives.starts must be > 0, got {d.starts}")
    require(
        d.validation_starts > 0, f"drives.validation_starts must be > 0, got {d.validation_starts}"
    )
    for name in ("heading_deg", "forward", "back", "sideways"):
        require(getattr(d, name) >= 0, f"drives.{name} must be >= 0, got {getattr(d, name)}")
    require(r.window > 0, f"recognition.window must be > 0, got {r.window}")
    require(
        r.baseline_window > 0,
        f"recognition.baseline_window must be > 0, got {r.baseline_window}",
    )
    require(r.part_radius > 0, f"recognition.part_radius must be > 0, got {r.part_radius}")


def configurations(cfg: Config) -> list[dict]:
    return [
        {"hidden": h, "route": r} for h, r in itertools.product(cfg.grid.hidden, cfg.grid.routes)
    ]


def drive_from_starts(cfg: Config, ae, route_name: str, stream: int, count: int):
    """The teacher's drives of one route from `count` perturbed starts drawn from the
    data key's `stream`: `(x [n, T, n_in], length [n], poses [n, T, 3], starts [n, 3])`.
    The training route is driven forward only, as for the training drive."""
    sp = sonar_experiment.sonar_params(cfg.robot)
    walls = jnp.asarray(sonar_experiment.walls(cfg))
    route = jnp.asarray(hospital.routes()[route_name])
    key = jax.random.fold_in(common.data_key(cfg.sweep.root_seed, 0), stream)
    key_starts, key_drives = jax.random.split(key)
    starts = sonar_experiment.perturbed_starts(
        cfg.drives, key_starts, count, nominal=hospital.start_pose(route)
    )
    forward_only = route_name == "training"

    def one(k, start):
        readings, motor, poses, _, length = sonar.teacher_log(
            k, route, walls, sp, start, forward_only
        )
        code = jax.vmap(lambda r: autoencoder.encode(ae, r))(readings)
        valid = (jnp.arange(readings.shape[0]) < length)[:, None]
        return jnp.where(valid, jnp.concatenate([code, motor], axis=1), 0.0), length, poses

    keys = jax.random.split(key_drives, count)
    x, length, poses = jax.jit(jax.vmap(one))(keys, starts)
    unfinished = int((np.asarray(length) >= cfg.robot.max_log_len).sum())
    require(
        unfinished == 0,
        f"robot.max_log_len ({cfg.robot.max_log_len}) is too short for {unfinished} of the "
        f"teacher's drives of the {route_name} route from perturbed starts; raise it",
    )
    return x, length, poses, starts


def make_data(cfg: Config):
    """The sonar sweep's data (training drives, autoencoder), each route's drive as its
    network's training log `train_x [routes, 1, T, n_in]`, and the held-out drives
    `drive_x [routes, starts, T, n_in]` with their lengths, poses and starts."""
    base = sonar_experiment.make_data(sonar_config(cfg))
    data = {"autoencoder": base["autoencoder"]}
    data["train_x"] = jnp.stack([base[f"{r}_x"] for r in cfg.grid.routes])[:, None]
    data["train_len"] = jnp.stack([base[f"{r}_len"] for r in cfg.grid.routes])[:, None]
    for stream, count, names in (
        (500, cfg.drives.starts, ("drive_x", "drive_len", "drive_poses", "starts")),
        (600, cfg.drives.validation_starts, ("val_x", "val_len", "val_poses", "val_starts")),
    ):
        drives = [
            drive_from_starts(
                cfg, base["autoencoder"], r, stream + sonar_experiment.ROUTES.index(r), count
            )
            for r in cfg.grid.routes
        ]
        for name, parts in zip(names, zip(*drives)):
            data[name] = jnp.stack(parts)
    del data["val_poses"], data["val_starts"]
    shortest = int(min(jnp.min(data["drive_len"]), jnp.min(data["val_len"])))
    require(
        cfg.grid.horizon < shortest,
        f"grid.horizon ({cfg.grid.horizon}) is not shorter than the shortest held-out drive "
        f"({shortest} steps)",
    )
    longest = int(max(jnp.max(data[name]) for name in ("train_len", "drive_len", "val_len")))
    for name in ("train_x", "drive_x", "drive_poses", "val_x"):
        data[name] = data[name][:, :, :longest]
    return data


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    confs = configurations(cfg)
    groups = []
    for h, (r, route) in itertools.product(cfg.grid.hidden, enumerate(cfg.grid.routes)):
        records = [
            {
                "config_id": confs.index({"hidden": h, "route": route}),
                "seed": seed,
                "lr": cfg.training.lr,
                "momentum": cfg.training.momentum,
            }
            for seed in range(cfg.sweep.seeds)
        ]
        spec = GroupSpec(
            n_in=cfg.abstraction.code + sonar.N_MOTOR,
            hidden=h,
            horizon=cfg.grid.horizon,
            route=r,
            root_seed=cfg.sweep.root_seed,
            eval_every=cfg.sweep.eval_every,
        )
        groups.append(Group(name=f"h{h}_{route}", static=spec, rows=table(records)))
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
    return common.init_network(spec.root_seed, row, spec.n_in, spec.hidden, spec.horizon)


def block(spec: GroupSpec, state, row, data, eval_index):
    """Train `eval_every` passes over the route's drive, then evaluate: the offline error
    on it and the online error on the held-out drives of its own and the other routes."""
    x, length = data["train_x"][spec.route], data["train_len"][spec.route]
    params, velocity, losses = elman.train_passes(
        state["params"],
        state["velocity"],
        x,
        length,
        spec.eval_every,
        lr=row["lr"],
        momentum=row["momentum"],
    )
    drive_x, drive_len = data["drive_x"], data["drive_len"]
    totals = recognition_common.online_totals(
        params, drive_x.reshape(-1, *drive_x.shape[2:]), drive_len.reshape(-1)
    ).reshape(drive_len.shape)
    own = jnp.arange(drive_len.shape[0])[:, None] == spec.route
    values = jnp.stack(
        [
            sonar_experiment.offline_error(params, x[0], length[0]),
            jnp.where(own, totals, 0.0).sum() / jnp.where(own, drive_len, 0).sum(),
            jnp.where(own, 0.0, totals).sum() / jnp.where(own, 0, drive_len).sum(),
            losses.mean(),
        ]
    )
    passes = state["passes"] + spec.eval_every
    return {"params": params, "velocity": velocity, "passes": passes}, values


def point_to_route(points: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
    """Distance from each point `[..., 2]` to the polyline through `waypoints [K, 2]`."""
    a, b = waypoints[:-1], waypoints[1:]  # segments [K-1, 2]
    ab = b - a
    p = points[..., None, :]  # [..., 1, 2]
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.sum(ab * ab, axis=-1), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    return np.linalg.norm(p - nearest, axis=-1).min(axis=-1)


def parting_steps(poses, length, routes: tuple[str, ...], radius: float) -> np.ndarray:
    """Per drive `[routes, drives]`, the first step at which the robot is farther than
    `radius` from every other route: where its route has parted from theirs."""
    waypoints = hospital.routes()
    steps = np.arange(poses.shape[-2])
    out = np.zeros(length.shape, np.int32)
    for i, name in enumerate(routes):
        near = np.stack(
            [
                point_to_route(poses[i, ..., :2], waypoints[other]) <= radius
                for other in routes
                if other != name
            ]
        ).any(axis=0)  # [drives, T]
        apart = ~near & (steps < length[i][:, None])
        out[i] = np.where(apart.any(-1), apart.argmax(-1), length[i])
    return out


def finish(cfg: Config, plan: Plan, states, out: Path) -> None:
    """Recognise every held-out drive with each seed's bank and with the baseline; write
    `recognition.npz`, `recognition.json` and `recognition.md` into `out`."""
    data = plan.data
    seeds = cfg.sweep.seeds
    length = np.asarray(data["drive_len"])
    parting = parting_steps(
        np.asarray(data["drive_poses"]), length, cfg.grid.routes, cfg.recognition.part_radius
    )
    banks = []
    for h in cfg.grid.hidden:
        per_route = [
            state["params"]
            for group, state in zip(plan.groups, states)
            if group.static.hidden == h  # groups in route order, rows in seed order
        ]
        banks.append(({"hidden": h}, jax.tree.map(lambda *a: np.stack(a, axis=1), *per_route)))
    recognition_common.analyse(
        out,
        banks,
        {k: data[k] for k in recognition_common.INPUTS},
        False,
        np.broadcast_to(length, (seeds, *length.shape)),
        np.broadcast_to(parting, (seeds, *parting.shape)),
        cfg.grid.routes,
        cfg.recognition.window,
        cfg.recognition.baseline_window,
        [1] * len(banks),
        {"starts": np.asarray(data["starts"])},
        scan=WINDOW_SCAN,
    )
