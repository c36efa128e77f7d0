"""Q-learning from prediction error for the sonar robot (protocol §4), on the trained
networks of a finished sonar run (read from its checkpoints).

One agent per longest-horizon, largest network of the run (10 runs at the paper scale)
[ours: the runs differ in the network as well as in their own keys]. Every episode starts
from a fresh draw of the perturbed-start distribution; the reward is 1 for online error
below `good_below`, `middle` below `end_above`, and the episode ends above it. A collision
stops the robot; with `[schedule] collision_ends` it also ends the episode. With
`[agent] replay_batch` (an ablation option, beyond the protocol) every step that learns
also replays stored transitions (`rl.Replay`). At the end (`finish`) every agent drives
greedily from the sonar run's own perturbed starts.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.algorithms import rl
from jaxloc.envs import hospital, sonar
from jaxloc.experiments import common, rl_common
from jaxloc.experiments import sonar as source_sweep
from jaxloc.models import autoencoder
from jaxloc.runtime import results, runs
from jaxloc.runtime.config import require
from jaxloc.runtime.plan import Group, Plan
from jaxloc.tasks import sonar_route

METRICS = ("steps", "arrived", "collisions", "ended_by_error")
configurations = None  # its configurations are those of the source run
EXTRA_FILES = ("greedy.npz", "greedy.json")


@dataclasses.dataclass(frozen=True)
class SourceSection:
    results: str = "results/sonar"  # a finished sonar run (relative to the repo)


@dataclasses.dataclass(frozen=True)
class ScheduleSection:
    episodes: int = 20_000
    epoch: int = 100
    chunk_episodes: int = 1_000
    max_steps: int = 700
    collision_ends: bool = False  # [ours] a collision stops the robot; True: ends the episode
    # Thesis: "episodes are not terminated when the online prediction error exceeds the
    # limit set for training" in the greedy drives; True ends them there.
    greedy_ends_on_error: bool = False
    root_seed: int = 0


@dataclasses.dataclass(frozen=True)
class AgentSection(rl_common.QAgentSection):
    """protocol §4: discount 0.96, constant exploration epsilon 0.01, reward 1 / 0.1 / end at
    0.03 / 0.1875."""

    discount: float = 0.96
    epsilon: float = 0.01
    good_below: float = 0.03
    end_above: float = 0.1875
    middle: float = 0.1
    end_reward: float = 0.0
    # Beyond the protocol's online updates (an ablation option): after each online
    # update, one update on `replay_batch` of the agent's last `replay_size` transitions.
    replay_batch: int = 0  # 0: none (protocol §4)
    replay_size: int = 10_000


@dataclasses.dataclass(frozen=True)
class Config:
    source: SourceSection = SourceSection()
    schedule: ScheduleSection = ScheduleSection()
    agent: AgentSection = AgentSection()


@dataclasses.dataclass(frozen=True)
class GroupSpec:
    hidden: int
    q_hidden: int
    replay_batch: int
    replay_size: int
    schedule: ScheduleSection
    control: source_sweep.ControlSection
    robot: source_sweep.RobotSection


def validate(cfg: Config) -> None:
    s = cfg.schedule
    for name in ("episodes", "epoch", "chunk_episodes", "max_steps"):
        require(getattr(s, name) > 0, f"schedule.{name} must be > 0, got {getattr(s, name)}")
    require(s.root_seed >= 0, f"schedule.root_seed must be >= 0, got {s.root_seed}")
    require(
        s.chunk_episodes % s.epoch == 0,
        f"schedule.chunk_episodes ({s.chunk_episodes}) "
        f"must be a multiple of schedule.epoch ({s.epoch})",
    )
    require(
        s.episodes % s.chunk_episodes == 0,
        f"schedule.episodes ({s.episodes}) must be a "
        f"multiple of schedule.chunk_episodes ({s.chunk_episodes})",
    )
    rl_common.check_q_agent(cfg.agent)
    require(
        0 <= cfg.agent.epsilon <= 1, f"agent.epsilon must be in [0, 1], got {cfg.agent.epsilon}"
    )
    a = cfg.agent
    require(a.replay_batch >= 0, f"agent.replay_batch must be >= 0, got {a.replay_batch}")
    require(a.replay_size > 0, f"agent.replay_size must be > 0, got {a.replay_size}")
    source_sweep.check_finished_run(results.source_folder(cfg.source.results))


def check_finished_run(folder: Path) -> Config:
    return runs.finished_run_config(folder, "sonar_rl", Config)


def trained_agents(folder: Path) -> tuple[Config, rl.QParams]:
    """`(config, q)` of a finished run: its agents' final Q networks (numpy), stacked over
    agents; agent `i` learned on the source run's network of seed `i`."""
    cfg = check_finished_run(folder)
    s = cfg.schedule
    (state,) = runs.final_states(folder, s.episodes, s.chunk_episodes)
    return cfg, {k: np.asarray(v) for k, v in state["q"].items()}


def make_plan(cfg: Config) -> Plan:
    validate(cfg)
    source_cfg, network, rows = source_sweep.largest_networks(
        results.source_folder(cfg.source.results)
    )
    n, h = network["horizon"], network["hidden"]
    source_data = source_sweep.make_data(source_cfg)
    data = {
        "autoencoder": source_data["autoencoder"],
        "walls": jnp.asarray(source_sweep.walls(source_cfg)),
        "goal": jnp.asarray(hospital.routes()["training"][-1]),
        "sonar": source_sweep.sonar_params(source_cfg.robot),
        "agent": rl_common.agent_params(cfg.agent),
        "epsilon": jnp.float32(cfg.agent.epsilon),
        "starts": jnp.asarray(source_sweep.control_starts(source_cfg)),
    }
    spec = GroupSpec(
        hidden=h,
        q_hidden=cfg.agent.q_hidden,
        replay_batch=cfg.agent.replay_batch,
        replay_size=cfg.agent.replay_size,
        schedule=cfg.schedule,
        control=source_cfg.control,
        robot=source_cfg.robot,
    )
    group = Group(name=f"n{n}_h{h}", static=spec, rows=rows)
    s = cfg.schedule
    return Plan(
        groups=(group,),
        data=data,
        metric_names=METRICS,
        passes=s.episodes,
        eval_every=s.epoch,
        chunk_passes=s.chunk_episodes,
        configurations=(network,),
        unit="episode",
    )


def init(spec: GroupSpec, row, data):
    key = common.experiment_key(spec.schedule.root_seed, row["config_id"], row["seed"])
    n_in = data["autoencoder"]["w_enc"].shape[1] + sonar.N_MOTOR + spec.hidden
    q = rl.init_q(jax.random.fold_in(key, 0), n_in, spec.q_hidden, sonar.N_COMMANDS)
    state = {"q": q, "velocity": jax.tree.map(jnp.zeros_like, q)}
    if spec.replay_batch:
        state["replay"] = rl.Replay.empty(spec.replay_size, n_in)
    return state


def episode(
    spec: GroupSpec,
    q,
    velocity,
    row,
    data,
    key,
    start,
    eps,
    learn,
    record: int = 0,
    replay=None,
    end_on_error=True,
):
    """`sonar_route.q_episode` of the agent; with `replay`, its buffer is returned last."""

    def encoder(readings):
        return autoencoder.encode(data["autoencoder"], readings)

    return sonar_route.q_episode(
        key,
        q,
        velocity,
        row["net"],
        data["agent"],
        data["walls"],
        data["sonar"],
        encoder,
        start,
        data["goal"],
        spec.control.arrive_radius,
        eps,
        learn,
        spec.schedule.max_steps,
        record_steps=record,
        collision_ends=spec.schedule.collision_ends,
        replay=replay,
        replay_batch=spec.replay_batch,
        end_on_error=end_on_error,
    )


def block(spec: GroupSpec, state, row, data, eval_index):
    """One epoch: `(state, means of steps, arrived, collisions, ended_by_error)`."""
    s = spec.schedule
    key = jax.random.fold_in(common.experiment_key(s.root_seed, row["config_id"], row["seed"]), 1)

    def one(carry, i):
        q, velocity, replay = carry
        k = jax.random.fold_in(key, eval_index * s.epoch + i)
        k_start, k_run = jax.random.split(k)
        start = source_sweep.perturbed_starts(spec.control, k_start, 1)[0]
        q, velocity, stats, steps, ended, *rest = episode(
            spec, q, velocity, row, data, k_run, start, data["epsilon"], True, replay=replay
        )
        replay = rest[0] if rest else None
        values = jnp.stack(
            [
                steps.astype(jnp.float32),
                (stats["arrived_at"] >= 0).astype(jnp.float32),
                stats["collisions"].astype(jnp.float32),
                ended.astype(jnp.float32),
            ]
        )
        return (q, velocity, replay), values

    carry = (state["q"], state["velocity"], state.get("replay"))
    (q, velocity, replay), values = jax.lax.scan(one, carry, jnp.arange(s.epoch))
    new_state = {"q": q, "velocity": velocity}
    if replay is not None:
        new_state["replay"] = replay
    return new_state, values.mean(axis=0)


# What `outcomes` reads of every agent's entry in `greedy.json`.
OUTCOMES = (
    "first_corner_missed",
    "arrivals",
    "not_ended_by_error",
    "runs_with_collisions",
    "mean_steps",
)


def outcomes(folder: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The greedy drives of a finished run's agents, agent by agent: `(configuration,
    {name: values [agents]})` of `OUTCOMES`."""
    folder = Path(folder)
    greedy = json.loads((folder / "greedy.json").read_text())
    per_agent = sorted(greedy["per_agent"], key=lambda a: a["seed"])
    (network,) = results.configurations_of(results.load_metrics(folder))
    return network, {k: np.array([a[k] for a in per_agent]) for k in OUTCOMES}


def finish(cfg: Config, plan: Plan, states, out: Path) -> None:
    """Every agent drives greedily (no exploration, no learning, not ended by the error
    limit unless `schedule.greedy_ends_on_error`) from the sonar run's perturbed starts;
    writes `greedy.npz` and `greedy.json` (`not_ended_by_error`: the drives whose error
    never crossed the limit)."""
    group, data = plan.groups[0], plan.data
    spec, s = group.static, cfg.schedule
    route = hospital.routes()["training"]

    @jax.jit
    def drive_all(q, row):
        keys = jax.random.split(
            jax.random.fold_in(
                common.experiment_key(s.root_seed, row["config_id"], row["seed"]), 2
            ),
            data["starts"].shape[0],
        )

        def one(start, key):
            _, _, stats, steps, ended = episode(
                spec,
                q,
                jax.tree.map(jnp.zeros_like, q),
                row,
                data,
                key,
                start,
                0.0,
                False,
                record=s.max_steps,
                end_on_error=s.greedy_ends_on_error,
            )
            return stats, steps, ended

        return jax.vmap(one)(data["starts"], keys)

    per_agent, arrays = [], {}
    for i in range(group.size):
        row = jax.tree.map(lambda v, i=i: jnp.asarray(v[i]), group.rows)
        q = jax.tree.map(lambda a, i=i: jnp.asarray(a[i]), states[0]["q"])
        stats, steps, ended = jax.device_get(drive_all(q, row))
        poses = np.concatenate([stats["positions"], stats["headings"][..., None]], axis=-1)
        corner = sonar_route.first_corner(poses, steps, route, spec.control.corner_radius)
        per_agent.append(
            {
                "seed": i,
                "not_ended_by_error": int((~ended).sum()),
                "arrivals": int((stats["arrived_at"] >= 0).sum()),
                "runs_with_collisions": int((stats["collisions"] > 0).sum()),
                "collisions": int(stats["collisions"].sum()),
                "first_corner_missed": int((~corner["made"]).sum()),
                "first_corner_went_straight": int(corner["went_straight"].sum()),
                "mean_steps": float(steps.mean()),
            }
        )
        for k, v in (
            ("positions", stats["positions"]),
            ("collided", stats["collided"]),
            ("steps", steps),
            ("collisions", stats["collisions"]),
            ("arrived_at", stats["arrived_at"]),
            ("headings", stats["headings"]),
            ("ended", corner["ended"].astype(np.float32)),
        ):
            arrays.setdefault(k, []).append(v)
    stacked = {k: np.stack(v) for k, v in arrays.items()}
    stacked.update(
        starts=np.asarray(data["starts"]), walls=np.asarray(data["walls"]), route_training=route
    )
    totals = {
        k: sum(a[k] for a in per_agent) for k in per_agent[0] if k not in ("seed", "mean_steps")
    }
    results.atomic_write_npz(out / "greedy.npz", **stacked)
    results.atomic_write_json(
        out / "greedy.json",
        {
            "starts": int(data["starts"].shape[0]),
            "max_steps": s.max_steps,
            "per_agent": per_agent,
            "totals": totals,
        },
    )
