"""What the sweeps over a finished run's networks share: the Q agent's config section
and its checks, the agent parameters `jaxloc.algorithms.rl` reads, a network carried in a batch row,
and the groups of a grid-world run's networks."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from jaxloc.algorithms import rl
from jaxloc.envs import grid_world as gw
from jaxloc.experiments import grid_world as source_sweep
from jaxloc.runtime import results
from jaxloc.runtime.config import ConfigError, require
from jaxloc.runtime.plan import Group


@dataclasses.dataclass(frozen=True)
class SourceSection:
    results: str = "results/grid_world"  # a finished grid-world run (relative to the repo)
    horizons: tuple[int, ...] = (10,)  # the networks that get an agent


@dataclasses.dataclass(frozen=True)
class QAgentSection:
    """The Q-network, its learning and the reward from the online error (protocol §3)."""

    q_hidden: int = 30
    lr: float = 0.01
    momentum: float = 0.5
    discount: float = 0.9
    good_below: float = 0.05
    end_above: float = 0.2
    good: float = 1.0
    middle: float = 0.0
    end_reward: float = -1.0


def check_q_agent(a: QAgentSection) -> None:
    require(a.q_hidden > 0, f"agent.q_hidden must be > 0, got {a.q_hidden}")
    require(a.lr > 0, f"agent.lr must be > 0, got {a.lr}")
    require(0 <= a.momentum < 1, f"agent.momentum must be in [0, 1), got {a.momentum}")
    require(0 <= a.discount < 1, f"agent.discount must be in [0, 1), got {a.discount}")
    require(
        a.good_below <= a.end_above,
        f"agent.good_below ({a.good_below}) exceeds agent.end_above ({a.end_above})",
    )


def agent_params(a: QAgentSection) -> rl.Agent:
    fields = {f.name for f in dataclasses.fields(rl.Agent)}
    return rl.Agent(**{k: v for k, v in dataclasses.asdict(a).items() if k in fields})


def check_grid_source(source: SourceSection) -> None:
    """The grid-world run exists, has finished and trained networks of `source.horizons`."""
    folder = results.source_folder(source.results)
    source_cfg = source_sweep.check_finished_run(folder)
    missing = sorted(set(source.horizons) - set(source_cfg.grid.horizons))
    require(
        not missing,
        f"source.horizons {missing} are not in the grid-world run in "
        f"{folder} (it has {list(source_cfg.grid.horizons)})",
    )


@dataclasses.dataclass(frozen=True)
class GridSource:
    """A finished grid-world run's networks as groups of batch rows (one group per
    network shape; rows `config_id`, `seed`, `train_logs` and `net`, the network's
    weights), with its worlds and training logs."""

    groups: tuple[Group, ...]
    configurations: tuple[dict, ...]
    world: gw.GridWorldParams
    worlds: np.ndarray  # [seeds, size, size, 3]
    # The training logs the networks learned from, cut after the longest: `train_x`
    # [seeds, logs, T, 7] and `train_len` [seeds, logs]; a network read the first
    # `train_logs` of its seed's.
    train_logs: dict[str, np.ndarray]


def grid_source(source: SourceSection, make_spec: Callable[..., object]) -> GridSource:
    """The networks of `source.horizons`; `make_spec(network, world)` gives a group's
    static spec from `{"horizon", "hidden"}` and the run's `GridWorldParams`. Networks
    must have been trained with `command_chosen = "before_sensing"`, the order the
    agents' inputs follow."""
    folder = results.source_folder(source.results)
    source_cfg, networks = source_sweep.trained_networks(folder)
    source_confs = source_sweep.configurations(source_cfg)
    chosen = [cid for cid, c in enumerate(source_confs) if c["horizon"] in source.horizons]
    new_id = {cid: i for i, cid in enumerate(chosen)}
    gp = source_sweep.world_params(source_cfg.world)
    if gp.command_chosen != "before_sensing":
        raise ConfigError(
            f"{folder}: agents learn on networks trained with world.command_chosen = "
            f'"before_sensing" only, not {gp.command_chosen!r}'
        )
    groups = []
    for net in networks:
        if net["horizon"] not in source.horizons:
            continue
        rows = {
            "config_id": np.array([new_id[c] for c in net["config_id"]], np.int32),
            "seed": net["seed"],
            "train_logs": np.array(
                [source_confs[c]["train_logs"] for c in net["config_id"]], np.int32
            ),
            "net": net["params"],
        }
        name = f"n{net['horizon']}_h{net['hidden']}"
        groups.append(Group(name=name, static=make_spec(net, gp), rows=rows))
    data = source_sweep.make_data(source_cfg)
    longest = int(np.max(data["train_len"]))
    return GridSource(
        groups=tuple(groups),
        configurations=tuple(source_confs[cid] for cid in chosen),
        world=gp,
        worlds=data["world"],
        train_logs={"train_x": data["train_x"][:, :, :longest], "train_len": data["train_len"]},
    )
