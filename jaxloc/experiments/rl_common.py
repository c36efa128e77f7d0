"""What the Q-learning sweeps share: the Q agent's config section and its checks, the
agent parameters `jaxloc.rl` reads, and a network carried in a batch row."""

from __future__ import annotations

import dataclasses

from jaxloc import rl
from jaxloc.config import require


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


def network(row) -> dict:
    """The anticipation network of a batch row (its `net_*` columns)."""
    return {k[len("net_") :]: v for k, v in row.items() if k.startswith("net_")}
