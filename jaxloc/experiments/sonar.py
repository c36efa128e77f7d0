"""The simulated-hospital sonar experiments (protocol §4): abstraction, anticipation,
online error and control.

Data: one teacher drive of each route (training, overlapping, different) from the
nominal start [ours: one log per route, shared by every experiment; experiments differ
in their initial weights]. An autoencoder 16-8-16 learns the training log's sonar
readings first (before the compiled program: one network, seconds); its code is the
sensor part of `x_t`, so `x_t` has 8 + 8 values. Then horizon x hidden anticipation
networks, `seeds` experiments each, train on the training log in one compiled program,
evaluated every `eval_every` passes (offline error on the three logs). At the end
(`finish`), every longest-horizon, largest network drives the robot from the same
perturbed starts by predictive control, beside open-loop replay of the logged commands,
and its online error per step on the three routes is recorded.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.algorithms import metrics
from jaxloc.envs import hospital, sonar
from jaxloc.experiments import common
from jaxloc.models import autoencoder, elman
from jaxloc.runtime import results, runs
from jaxloc.runtime.config import ConfigError, require
from jaxloc.runtime.plan import Plan
from jaxloc.tasks import sonar_route

METRICS = ("train", "overlapping", "different", "train_loss")
ROUTES = ("training", "overlapping", "different")
EXTRA_FILES = ("control.npz", "control.json")  # written by `finish`


@dataclasses.dataclass(frozen=True)
class GridSection:
    horizons: tuple[int, ...] = (1, 80)
    hidden: tuple[int, ...] = (20, 40, 80)


@dataclasses.dataclass(frozen=True)
class AbstractionSection:
    code: int = 8
    passes: int = 10_000
    lr: float = 1e-4
    momentum: float = 0.5
    eval_every: int = 100  # points of the abstraction training curve


@dataclasses.dataclass(frozen=True)
class WorldSection:
    floor_plan: str = "regular"  # [ours] one of `hospital.FLOOR_PLANS`


@dataclasses.dataclass(frozen=True)
class RobotSection:
    max_log_len: int = 600
    velocity_noise: float = 0.01
    angular_velocity_noise: float = 0.01
    range_noise: float = 0.02


@dataclasses.dataclass(frozen=True)
class ControlSection:
    starts: int = 30
    lookahead: int = 80
    max_steps: int = 700  # [ours] about 1.5 x the training log
    arrive_radius: float = 1.0  # [ours] m from the last waypoint (the teacher stops ~0.4 m short)
    corner_radius: float = 1.0  # [ours] "first corner made": within this of the second leg's middle
    heading_deg: float = 4.0
    forward: float = 2.0
    back: float = 0.5
    sideways: float = 0.1


@dataclasses.dataclass(frozen=True)
class Config:
    sweep: common.SweepSection = common.SweepSection(seeds=10)
    grid: GridSection = GridSection()
    training: common.TrainingSection = common.TrainingSection()
    abstraction: AbstractionSection = AbstractionSection()
    world: WorldSection = WorldSection()
    robot: RobotSection = RobotSection()
    control: ControlSection = ControlSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    n_in: int  # code + motor part
    hidden: int
    horizon: int
    root_seed: int
    eval_every: int


def sonar_params(r: RobotSection) -> sonar.SonarParams:
    return sonar.SonarParams(
        max_log_len=r.max_log_len,
        velocity_noise=r.velocity_noise,
        angular_velocity_noise=r.angular_velocity_noise,
        range_noise=r.range_noise,
    )


def check_world(w: WorldSection) -> None:
    require(
        w.floor_plan in hospital.FLOOR_PLANS,
        f"world.floor_plan must be one of {', '.join(hospital.FLOOR_PLANS)}, got {w.floor_plan!r}",
    )


def walls(cfg) -> np.ndarray:
    """The wall segments of the floor plan `cfg` (a sonar run's config) names."""
    return hospital.walls(cfg.world.floor_plan)


def validate(cfg: Config) -> None:
    common.check_sweep(cfg.sweep)
    common.check_training(cfg.training)
    common.require_plain_training(cfg.training, "sonar")
    g, a, r, c = cfg.grid, cfg.abstraction, cfg.robot, cfg.control
    common.check_sizes("grid.horizons", g.horizons)
    common.check_sizes("grid.hidden", g.hidden)
    for name in ("code", "passes", "eval_every"):
        require(getattr(a, name) > 0, f"abstraction.{name} must be > 0, got {getattr(a, name)}")
    require(
        a.passes % a.eval_every == 0,
        f"abstraction.passes ({a.passes}) must be a "
        f"multiple of abstraction.eval_every ({a.eval_every})",
    )
    require(a.lr > 0, f"abstraction.lr must be > 0, got {a.lr}")
    require(0 <= a.momentum < 1, f"abstraction.momentum must be in [0, 1), got {a.momentum}")
    check_world(cfg.world)
    require(r.max_log_len >= 100, f"robot.max_log_len must be >= 100, got {r.max_log_len}")
    for name in ("velocity_noise", "angular_velocity_noise", "range_noise"):
        require(getattr(r, name) >= 0, f"robot.{name} must be >= 0, got {getattr(r, name)}")
    for name in ("starts", "lookahead", "max_steps", "arrive_radius", "corner_radius"):
        require(getattr(c, name) > 0, f"control.{name} must be > 0, got {getattr(c, name)}")
    require(
        c.lookahead <= max(g.horizons),
        f"control.lookahead ({c.lookahead}) exceeds the longest horizon ({max(g.horizons)})",
    )
    for name in ("heading_deg", "forward", "back", "sideways"):
        require(getattr(c, name) >= 0, f"control.{name} must be >= 0, got {getattr(c, name)}")


def configurations(cfg: Config) -> list[dict]:
    return [
        {"horizon": n, "hidden": h}
        for n, h in itertools.product(cfg.grid.horizons, cfg.grid.hidden)
    ]


def drive_routes(cfg: Config):
    """Teacher drives of the three routes (numpy dict of `{route}_{readings, motor, poses,
    collisions, len}`). The training route is driven forward only (protocol §4); the thesis
    says nothing of how the other two were driven, and they need turns in place [ours]."""
    sp = sonar_params(cfg.robot)
    floor = jnp.asarray(walls(cfg))
    key = common.data_key(cfg.sweep.root_seed, 0)
    out = {}
    for i, name in enumerate(ROUTES):
        route = jnp.asarray(hospital.routes()[name])
        drive = jax.jit(sonar.teacher_log, static_argnums=(3, 5))
        readings, motor, poses, collisions, length = drive(
            jax.random.fold_in(key, i), route, floor, sp, None, name == "training"
        )
        # A drive that fills the whole log did not reach its end: the log would be cut.
        require(
            int(length) < cfg.robot.max_log_len,
            f"robot.max_log_len ({cfg.robot.max_log_len}) is too short for the teacher's "
            f"drive of the {name} route; raise it",
        )
        for field, value in (
            ("readings", readings),
            ("motor", motor),
            ("poses", poses),
            ("collisions", collisions),
            ("len", length),
        ):
            out[f"{name}_{field}"] = np.asarray(value)
    shortest = min(int(out[f"{name}_len"]) for name in ROUTES)
    require(
        max(cfg.grid.horizons) < shortest,
        f"grid.horizons: a horizon of {max(cfg.grid.horizons)} needs teacher drives "
        f"longer than that; the shortest has {shortest} steps",
    )
    return out


def train_abstraction(cfg: Config, readings, length):
    """The autoencoder on the training log: `(params, curve [passes / eval_every])`."""
    a = cfg.abstraction
    key = jax.random.fold_in(common.data_key(cfg.sweep.root_seed, 0), 100)
    params = autoencoder.init_params(key, sonar.N_SONARS, a.code)

    @jax.jit
    def run(params):
        def block(carry, _):
            def one(carry, _):
                return autoencoder.train_pass(*carry, readings, length, a.lr, a.momentum), None

            carry, _ = jax.lax.scan(one, carry, None, length=a.eval_every)
            return carry, autoencoder.log_error(carry[0], readings, length)

        (params, _), curve = jax.lax.scan(
            block,
            (params, jax.tree.map(jnp.zeros_like, params)),
            None,
            length=a.passes // a.eval_every,
        )
        return params, curve

    return run(params)


def make_data(cfg: Config):
    """Routes, the trained autoencoder and every log's sensorimotor vectors `x`."""
    drives = drive_routes(cfg)
    ae, curve = train_abstraction(
        cfg, jnp.asarray(drives["training_readings"]), jnp.asarray(drives["training_len"])
    )
    data = {"autoencoder": ae, "abstraction_curve": curve}
    for name in ROUTES:
        code = jax.vmap(lambda r: autoencoder.encode(ae, r))(
            jnp.asarray(drives[f"{name}_readings"])
        )
        length = drives[f"{name}_len"]
        valid = (np.arange(cfg.robot.max_log_len) < length)[:, None]
        data[f"{name}_x"] = jnp.where(
            valid, jnp.concatenate([code, jnp.asarray(drives[f"{name}_motor"])], axis=1), 0.0
        )
        data[f"{name}_len"] = jnp.asarray(length)
        data[f"{name}_poses"] = jnp.asarray(drives[f"{name}_poses"])
    return data


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    confs = configurations(cfg)
    groups = common.seed_groups(
        confs,
        cfg.sweep,
        cfg.training,
        lambda c: GroupSpec(
            n_in=cfg.abstraction.code + sonar.N_MOTOR,
            hidden=c["hidden"],
            horizon=c["horizon"],
            root_seed=cfg.sweep.root_seed,
            eval_every=cfg.sweep.eval_every,
        ),
    )
    return Plan(
        groups=groups,
        data=make_data(cfg),
        metric_names=METRICS,
        passes=cfg.sweep.passes,
        eval_every=cfg.sweep.eval_every,
        chunk_passes=cfg.sweep.chunk_passes,
        configurations=tuple(confs),
    )


def check_finished_run(folder: Path) -> Config:
    return runs.finished_run_config(folder, "sonar", Config)


def trained_networks(folder: Path, horizon: int, hidden: int) -> tuple[Config, dict]:
    """`(config, params)` of a finished sonar run's final `horizon`-step, `hidden`-unit
    networks, `params` stacked over its experiments (`{name: [seeds, ...]}`)."""
    cfg = check_finished_run(folder)
    confs = configurations(cfg)
    wanted = {"horizon": horizon, "hidden": hidden}
    if wanted not in confs:
        raise ConfigError(
            f"the sonar run in {folder} has no {horizon}-step {hidden}-hidden networks"
        )
    state = runs.final_states(folder, cfg.sweep.passes, cfg.sweep.chunk_passes)[confs.index(wanted)]
    return cfg, {k: np.asarray(v) for k, v in state["params"].items()}


def largest_networks(folder: Path) -> tuple[Config, dict, dict]:
    """The agents' networks of a finished sonar run: `(config, configuration, rows)`, its
    longest-horizon, largest networks as batch rows (`config_id` 0, `seed`, `net`)."""
    cfg = check_finished_run(folder)
    n, h = max(cfg.grid.horizons), max(cfg.grid.hidden)
    _, params = trained_networks(folder, n, h)
    seeds = params["w_in"].shape[0]
    rows = {
        "config_id": np.zeros(seeds, np.int32),
        "seed": np.arange(seeds, dtype=np.int32),
        "net": params,
    }
    return cfg, {"horizon": n, "hidden": h}, rows


def init(spec: GroupSpec, row, data):
    return common.init_network(spec.root_seed, row, spec.n_in, spec.hidden, spec.horizon)


def offline_error(params, x, length):
    preds, _ = elman.predict_log(params, x, length)
    return metrics.masked_mean(metrics.offline_prediction_error(preds, x, length), length)


def block(spec: GroupSpec, state, row, data, eval_index):
    """Train `eval_every` passes over the training log, then the offline errors."""
    params, velocity, losses = elman.train_passes(
        state["params"],
        state["velocity"],
        data["training_x"][None],
        data["training_len"][None],
        spec.eval_every,
        lr=row["lr"],
        momentum=row["momentum"],
    )
    passes = state["passes"] + spec.eval_every
    values = jnp.stack(
        [offline_error(params, data[f"{r}_x"], data[f"{r}_len"]) for r in ROUTES] + [losses.mean()]
    )
    return {"params": params, "velocity": velocity, "passes": passes}, values


# --- after training: online error and control -------------------------------------------


def perturbed_starts(c: ControlSection, key, n: int, nominal=None) -> jax.Array:
    """`[n, 3]` poses around `nominal` (default: the training route's start; protocol §4):
    heading +-`heading_deg`, forward up to `forward` m or back up to `back`, sideways up
    to `sideways` (uniform), forward and sideways taken along the nominal heading."""
    if nominal is None:
        nominal = hospital.start_pose(hospital.routes()["training"])
    k1, k2, k3 = jax.random.split(key, 3)
    turn = np.deg2rad(c.heading_deg) * jax.random.uniform(k1, (n,), minval=-1, maxval=1)
    along = jax.random.uniform(k2, (n,), minval=-c.back, maxval=c.forward)
    side = jax.random.uniform(k3, (n,), minval=-c.sideways, maxval=c.sideways)
    h = nominal[2]
    x = nominal[0] + along * np.cos(h) - side * np.sin(h)
    y = nominal[1] + along * np.sin(h) + side * np.cos(h)
    return jnp.stack([x, y, nominal[2] + turn], axis=1).astype(jnp.float32)


def control_starts(cfg: Config) -> np.ndarray:
    """The `control.starts` perturbed starts every method is compared from."""
    key = jax.random.fold_in(common.data_key(cfg.sweep.root_seed, 0), 200)
    return np.asarray(perturbed_starts(cfg.control, key, cfg.control.starts))


def control_outcomes(
    cfg: Config, data, params, methods=("replay", "predictive")
) -> dict[str, np.ndarray]:
    """Replay and/or predictive control of one network from every perturbed start (replay
    does not use the network: `params` may then be None)."""
    c = cfg.control
    sp = sonar_params(cfg.robot)
    floor = jnp.asarray(walls(cfg))
    route = hospital.routes()["training"]
    goal = jnp.asarray(route[-1])
    commands = jnp.argmax(data["training_x"][:, -sonar.N_COMMANDS :], axis=1)
    first = commands[0]
    key = jax.random.fold_in(common.data_key(cfg.sweep.root_seed, 0), 300)
    starts = jnp.asarray(control_starts(cfg))

    def encoder(readings):
        return autoencoder.encode(data["autoencoder"], readings)

    keys = jax.random.split(key, c.starts)
    out = {}
    for name in methods:
        make_policy = (
            sonar_route.replay(commands, data["training_len"])
            if name == "replay"
            else sonar_route.predictive(params, encoder, c.lookahead, first)
        )

        def drive(start, k, make_policy=make_policy):
            return sonar_route.drive(
                k, start, floor, sp, make_policy, goal, c.arrive_radius, c.max_steps
            )

        poses, collided, arrived_at = jax.jit(jax.vmap(drive))(starts, keys)
        corner = sonar_route.first_corner(poses, c.max_steps, route, c.corner_radius)
        out[f"{name}_poses"] = np.asarray(poses)
        out[f"{name}_collided"] = np.asarray(collided)
        out[f"{name}_arrived_at"] = np.asarray(arrived_at)
        out[f"{name}_corner_missed"] = ~corner["made"]
        out[f"{name}_corner_went_straight"] = corner["went_straight"]
        out[f"{name}_ended"] = corner["ended"].astype(np.float32)
    out["starts"] = np.asarray(starts)
    return out


# What `outcomes` reads of every seed's entry in `control.json`.
OUTCOMES = (
    "predictive_first_corner_missed",
    "predictive_arrivals",
    "predictive_runs_with_collisions",
    "replay_first_corner_missed",
    "online_total_training",
    "online_total_overlapping",
    "online_total_different",
)


def outcomes(folder: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The control and online error of a finished run's longest-horizon, largest
    networks, seed by seed: `(configuration, {name: values [seeds]})` of `OUTCOMES`."""
    summary = json.loads((Path(folder) / "control.json").read_text())
    per_seed = sorted(summary["per_seed"], key=lambda s: s["seed"])
    return summary["network"], {k: np.array([s[k] for s in per_seed]) for k in OUTCOMES}


def online_errors(data, params) -> dict[str, np.ndarray]:
    out = {}
    for r in ROUTES:
        preds, _ = elman.predict_log(params, data[f"{r}_x"], data[f"{r}_len"])
        out[f"online_{r}"] = np.asarray(
            metrics.online_prediction_error(preds, data[f"{r}_x"], data[f"{r}_len"])
        )
        out[f"offline_{r}"] = np.asarray(
            metrics.offline_prediction_error(preds, data[f"{r}_x"], data[f"{r}_len"])
        )
    return out


def finish(cfg: Config, plan: Plan, states, out: Path) -> None:
    """Control and per-step errors of every longest-horizon, largest network; writes
    `control.npz` (with the per-step errors) and `control.json` into `out`."""
    n, h = max(cfg.grid.horizons), max(cfg.grid.hidden)
    index = next(
        i for i, g in enumerate(plan.groups) if (g.static.horizon, g.static.hidden) == (n, h)
    )
    params_all = states[index]["params"]
    data = plan.data
    arrays, summary = {}, {"network": {"horizon": n, "hidden": h}, "per_seed": []}
    replay = control_outcomes(cfg, data, None, methods=("replay",))  # the same for every seed
    for seed in range(plan.groups[index].size):
        params = jax.tree.map(lambda a, s=seed: jnp.asarray(a[s]), params_all)
        outcome = {**replay, **control_outcomes(cfg, data, params, methods=("predictive",))}
        errors = online_errors(data, params)
        for k, v in {**outcome, **errors}.items():
            arrays.setdefault(k, []).append(v)
        lengths = {r: int(data[f"{r}_len"]) for r in ROUTES}
        summary["per_seed"].append(
            {
                "seed": seed,
                **{
                    f"{m}_{what}": int(v)
                    for m in ("replay", "predictive")
                    for what, v in (
                        ("arrivals", (outcome[f"{m}_arrived_at"] < cfg.control.max_steps).sum()),
                        ("collisions", outcome[f"{m}_collided"].sum()),
                        ("runs_with_collisions", outcome[f"{m}_collided"].any(axis=1).sum()),
                        ("first_corner_missed", outcome[f"{m}_corner_missed"].sum()),
                        ("first_corner_went_straight", outcome[f"{m}_corner_went_straight"].sum()),
                    )
                },
                **{f"online_total_{r}": float(errors[f"online_{r}"].sum()) for r in ROUTES},
                **{
                    f"online_mean_{r}": float(errors[f"online_{r}"].sum() / lengths[r])
                    for r in ROUTES
                },
            }
        )
    stacked = {k: np.stack(v) for k, v in arrays.items()}
    for r in ROUTES:
        stacked[f"{r}_len"] = np.asarray(data[f"{r}_len"])
        stacked[f"{r}_poses"] = np.asarray(data[f"{r}_poses"])
    stacked["abstraction_curve"] = np.asarray(data["abstraction_curve"])
    stacked["abstraction_eval_every"] = np.asarray(cfg.abstraction.eval_every)
    stacked["walls"] = walls(cfg)
    stacked["starts"] = stacked["starts"][0]  # the same for every network
    for name, waypoints in hospital.routes().items():
        stacked[f"route_{name}"] = waypoints
    summary["starts"], summary["lookahead"] = cfg.control.starts, cfg.control.lookahead
    per_seed = summary["per_seed"]
    # Replay's counts are those of one set of runs, repeated in every seed's entry.
    summary["totals"] = {
        k: per_seed[0][k] if k.startswith("replay") else sum(s[k] for s in per_seed)
        for k in per_seed[0]
        if k.endswith(("arrivals", "collisions", "first_corner_missed", "went_straight"))
    }
    summary["abstraction_final_error"] = float(np.asarray(data["abstraction_curve"])[-1])
    results.atomic_write_npz(out / "control.npz", **stacked)
    results.atomic_write_json(out / "control.json", summary)
