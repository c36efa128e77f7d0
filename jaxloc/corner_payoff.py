"""What the prediction-error reward pays for turning at the sonar route's first corner,
and what a sonar Q-learning run's agents expect there (protocol §4; the fidelity study).

`python -m jaxloc.corner_payoff [--agents results/sonar_rl] [--radius M] [--out DIR]
[--force]` reads a finished sonar Q-learning run (its agents' final Q networks, from its
checkpoints) and the sonar run whose networks they learned on. With each agent's network
it drives from that run's perturbed starts twice, with the same keys:

* `turn`: predictive control throughout (protocol §4's lookahead), which makes the
  corner from some of the starts;
* `straight`: the same drive until the robot first comes within `radius` of the first
  corner's waypoint (the *switch*; the teacher begins its turn 0.4 m before it), then
  FORWARD, as the agents drive there.

Both are scored with the agents' reward (the run's thresholds; an error above
`end_above` ends the drive, as it ends an episode) and discounted with the run's discount
from the switch on. Along the turn drive, from the switch on, the agent's greedy command
is compared with the network's. Writes to `DIR` (default `AGENTS/corner_payoff`):

* `payoff.json`, `payoff.md`: per network, over the starts whose drive reaches the
  switch: corners made, each drive's discounted return from the switch and mean reward
  over the `WINDOW` steps after it, drives the error ends there, and the agent's
  Q-values at the switch and greedy commands along the turn;
* `steps.npz`: per drive, the rewards, errors, positions, commands and route marks
  passed, and the switch; the agent's greedy command along the turn drive and the value
  of its own greedy commands (`saved_steps`);
* `provenance.json`, and `figures/` drawn by `jaxloc.plots.corner_payoff`.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.algorithms import control, rl
from jaxloc.envs import hospital, sonar
from jaxloc.experiments import sonar as sonar_sweep
from jaxloc.experiments import sonar_rl
from jaxloc.models import elman
from jaxloc.runtime import results
from jaxloc.runtime.cli import Parser, UsageError, check_analysis_folder
from jaxloc.runtime.config import ConfigError
from jaxloc.tasks.anticipation import Thresholds
from jaxloc.tasks.sonar_follow import SonarFollow, route_marks

RADIUS = 1.0  # [ours] m from the first corner's waypoint where the drives part
WINDOW = 100  # steps after the switch that the per-step means cover
DRIVES = ("turn", "straight")  # compared from the switch on
MODES = (*DRIVES, "agent")
COMMANDS = ("STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT", "FORWARD_LEFT", "FORWARD_RIGHT")


def drive(key, start, mode: str, net, params, first_command, lookahead: int, radius, q=None):
    """A drive of `SonarFollow` (`params`, its start replaced by `start [3]`) judged by
    `net`. `mode`: `"turn"`, predictive control with `net` (first command
    `first_command`); `"straight"`, the same until the first step within `radius` of the
    first corner's waypoint, FORWARD from there; `"agent"`, the greedy command of the Q
    network `q`. Step `t` moves and senses with `fold_in(key, t)`; an error above the
    thresholds' `end_above` ends the drive.

    Returns per step `[T]` (`T = params.max_steps_in_episode`): `reward` (0 once ended),
    `error`, `alive` (driven), `command`, `position [T, 2]` before the step, `distance`
    (route marks passed) and `obs [T, n_obs]` (the agent's state before the step); and
    `switch`, the first step within `radius` (`T` if none)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    env = SonarFollow()
    params = params.replace(starts=jnp.asarray(start)[None], net=net)
    corner = jnp.asarray(hospital.routes()["training"][1])
    n_steps = params.max_steps_in_episode
    n_in, _, _ = elman.shapes(net)
    commands_of_x = slice(n_in - sonar.N_COMMANDS, None)
    obs, state = env.reset_env(jax.random.fold_in(key, n_steps), params)

    def step(carry, t):
        obs, state, pending, predicted, switch, alive = carry
        near = jnp.linalg.norm(state.pose[:2] - corner) < radius
        switch = jnp.where((switch == n_steps) & near, t, switch)
        if mode == "agent":
            action = jnp.argmax(rl.q_values(q, obs))
        elif mode == "straight":
            action = jnp.where(switch <= t, sonar.FORWARD, predicted)
        else:
            action = predicted
        action = action.astype(jnp.int32)
        new_obs, new_state, reward, done, info = env.step_env(
            jax.random.fold_in(key, t), state, action, params
        )
        # The network's next command: the mean of its predictions of the next step's.
        pending = control.shift_and_add(pending, new_state.preds[:lookahead, commands_of_x])
        out = {
            "reward": jnp.where(alive, reward, 0.0),
            "error": info["error"],
            "alive": alive,
            "command": action,
            "position": state.pose[:2],
            "distance": info["distance"],
            "obs": obs,
        }
        predicted = jnp.argmax(pending[0]).astype(jnp.int32)
        return (new_obs, new_state, pending, predicted, switch, alive & ~done), out

    pending = jnp.zeros((lookahead, sonar.N_COMMANDS), jnp.float32)
    init = (obs, state, pending, jnp.int32(first_command), jnp.int32(n_steps), jnp.bool_(True))
    (*_, switch, _), out = jax.lax.scan(step, init, jnp.arange(n_steps))
    out["switch"] = switch
    return out


def discounted_from(rewards: np.ndarray, start: np.ndarray, discount: float) -> np.ndarray:
    """`sum_{t >= start} discount^(t - start) rewards[t]` per row: `rewards [N, T]`, `start
    [N]` (`T`: 0)."""
    t = np.arange(rewards.shape[-1])[None, :]
    weights = np.where(t >= start[:, None], discount ** (t - start[:, None]).clip(0), 0.0)
    return (rewards * weights).sum(axis=-1)


def returns_to_go(rewards: np.ndarray, discount: float) -> np.ndarray:
    """`G_t = rewards[t] + discount * G_{t+1}` along the last axis, 0 past the end."""
    out = np.zeros(rewards.shape, np.float64)
    ahead = np.zeros(rewards.shape[:-1])
    for t in range(rewards.shape[-1] - 1, -1, -1):
        ahead = rewards[..., t] + discount * ahead
        out[..., t] = ahead
    return out


def window_mean(values: np.ndarray, start: np.ndarray, window: int) -> np.ndarray:
    """Mean of `values [N, T]` over steps `start .. start + window - 1` (past `T`: 0)."""
    t = np.arange(values.shape[-1])[None, :]
    inside = (t >= start[:, None]) & (t < start[:, None] + window)
    return (values * inside).sum(axis=-1) / window


def analyse(agents: Path, radius: float = RADIUS, progress=None):
    """The three drives (`MODES`) of every agent's network from every perturbed start,
    and the agent's Q-values along its own and the turn drives: `(config, per-drive
    arrays, per-network rows)`."""
    cfg, q = sonar_rl.trained_agents(agents)
    source = results.source_folder(cfg.source.results)
    source_cfg, _, rows = sonar_sweep.largest_networks(source)
    data = sonar_sweep.make_data(source_cfg)
    c = source_cfg.control
    a = cfg.agent
    thresholds = Thresholds(
        good_below=a.good_below,
        end_above=a.end_above,
        good=a.good,
        middle=a.middle,
        end_reward=a.end_reward,
    )
    starts = jnp.asarray(sonar_sweep.control_starts(source_cfg))
    params = SonarFollow.params_for(
        jnp.asarray(sonar_sweep.walls(source_cfg)),
        starts,
        data["autoencoder"],
        jax.tree.map(lambda v: jnp.asarray(v[0]), rows["net"]),
        route_marks(hospital.routes()["training"]),
        mark_radius=c.corner_radius,
        thresholds=thresholds,
        robot=sonar_sweep.sonar_params(source_cfg.robot),
        max_steps_in_episode=c.max_steps,
    )
    first = int(jnp.argmax(data["training_x"][0, -sonar.N_COMMANDS :]))

    @jax.jit
    def network_drives(net, q_net, key):
        keys = jax.random.split(key, starts.shape[0])

        def every_mode(start, k):
            return {
                mode: drive(k, start, mode, net, params, first, c.lookahead, radius, q_net)
                for mode in MODES
            }

        out = jax.vmap(every_mode)(starts, keys)
        q_of = jax.vmap(jax.vmap(lambda s: rl.q_values(q_net, s)))
        out["q_turn"] = q_of(out["turn"].pop("obs"))
        out["q_agent"] = q_of(out["agent"].pop("obs"))
        del out["straight"]["obs"]
        return out

    n_agents = q["w1"].shape[0]
    if n_agents != rows["seed"].shape[0]:
        raise ConfigError(
            f"{agents} holds {n_agents} agents, its source {source} {rows['seed'].shape[0]} "
            "networks: not the run the agents learned on"
        )
    per_net = []
    for i in range(n_agents):
        net = jax.tree.map(lambda v, i=i: jnp.asarray(v[i]), rows["net"])
        q_net = {k: jnp.asarray(v[i]) for k, v in q.items()}
        # The drives' keys: a stream of their own, one per agent [ours].
        key = jax.random.fold_in(jax.random.key(cfg.schedule.root_seed), 7000 + i)
        per_net.append(jax.device_get(network_drives(net, q_net, key)))
        if progress:
            progress()
    arrays = {
        f"{mode}_{k}": np.stack([p[mode][k] for p in per_net])
        for mode in MODES
        for k in per_net[0][mode]
    }
    for name in ("q_turn", "q_agent"):
        arrays[name] = np.stack([p[name] for p in per_net])
    arrays["starts"] = np.asarray(starts)
    return cfg, arrays, [network_row(arrays, i, a.discount) for i in range(n_agents)]


def saved_steps(arrays: dict) -> dict:
    """What `steps.npz` keeps of the drives: every per-step array but the Q-values, of
    which the agent's greedy command along the turn drive and the value of its own
    greedy commands stay (the figures and `payoff.json` need no more)."""
    out = {k: v for k, v in arrays.items() if not k.startswith("q_")}
    out["turn_agent_command"] = arrays["q_turn"].argmax(axis=-1)
    out["agent_value"] = arrays["q_agent"].max(axis=-1)
    for k in out:  # small types: 10 agents' drives stay a few MB
        if k.endswith(("_command", "_distance")):
            out[k] = out[k].astype(np.int8)
        elif k.endswith(("_error", "_position", "_value")):
            out[k] = out[k].astype(np.float16)
    return out


def agent_calibration(arrays: dict, i: int, discount: float) -> dict:
    """The agent's own greedy drives: corners made, and how far its Q-value of each
    step's command lies above the discounted return that followed, before the agent's
    switch and over the `WINDOW` steps after it (means over the steps driven)."""
    q = arrays["q_agent"][i].max(axis=-1)  # the greedy command's value, [starts, T]
    alive = arrays["agent_alive"][i]
    excess = q - returns_to_go(arrays["agent_reward"][i], discount)
    switch = arrays["agent_switch"][i]
    t = np.arange(q.shape[-1])[None, :]
    before = alive & (t < switch[:, None])
    after = alive & (t >= switch[:, None]) & (t < switch[:, None] + WINDOW)
    row = {
        "agent_made_corner": int((arrays["agent_distance"][i].max(axis=-1) >= 1).sum()),
        "agent_reached_switch": int((switch < q.shape[-1]).sum()),
        "agent_q_excess_before": float(excess[before].mean()) if before.any() else None,
        "agent_q_excess_after": float(excess[after].mean()) if after.any() else None,
    }
    return row


def network_row(arrays: dict, i: int, discount: float) -> dict:
    """One network's figures: the two drives over the starts whose turn drive reaches
    the switch, and the agent's own drives from every start."""
    switch = arrays["turn_switch"][i]
    n_steps = arrays["turn_reward"].shape[-1]
    reached = switch < n_steps
    row = {"seed": i, "starts": int(switch.size), "reached_switch": int(reached.sum())}
    row.update(agent_calibration(arrays, i, discount))
    if not reached.any():
        return row
    s = switch[reached]
    made = arrays["turn_distance"][i][reached].max(axis=-1) >= 1
    row["turn_made_corner"] = int(made.sum())
    row["straight_made_corner"] = int((arrays["straight_distance"][i][reached].max(-1) >= 1).sum())
    for name in DRIVES:
        rewards = arrays[f"{name}_reward"][i][reached]
        alive = arrays[f"{name}_alive"][i][reached]
        ret = discounted_from(rewards, s, discount)
        row[f"{name}_return"] = float(ret.mean())
        row[f"{name}_return_made"] = float(ret[made].mean()) if made.any() else None
        row[f"{name}_reward_per_step"] = float(window_mean(rewards, s, WINDOW).mean())
        row[f"{name}_ended_in_window"] = int((window_mean(alive, s, WINDOW) < 1).sum())
    q = arrays["q_turn"][i][reached]  # [starts, T, actions]
    at_switch = q[np.arange(len(s)), s]
    row["q_forward_at_switch"] = float(at_switch[:, sonar.FORWARD].mean())
    row["q_best_at_switch"] = float(at_switch.max(axis=-1).mean())
    greedy_at_switch = np.bincount(at_switch.argmax(-1), minlength=sonar.N_COMMANDS)
    row["greedy_at_switch"] = dict(zip(COMMANDS, greedy_at_switch.tolist(), strict=True))
    # Along the turns that make the corner: where the network turns right, does the agent?
    t = np.arange(q.shape[1])[None, :]
    window = (t >= s[:, None]) & (t < s[:, None] + WINDOW) & arrays["turn_alive"][i][reached]
    turning = window & made[:, None] & (arrays["turn_command"][i][reached] == sonar.FORWARD_RIGHT)
    greedy = q.argmax(axis=-1)
    row["turn_right_steps"] = int(turning.sum())
    if turning.any():
        row["agent_turns_right"] = float((greedy[turning] == sonar.FORWARD_RIGHT).mean())
        row["agent_forward"] = float((greedy[turning] == sonar.FORWARD).mean())
        gap = q[..., sonar.FORWARD] - q[..., sonar.FORWARD_RIGHT]
        row["q_forward_minus_right"] = float(gap[turning].mean())
    return row


def summarize(rows: list[dict]) -> dict:
    """Totals and means over networks, and the paired return difference where the turn
    drive made the corner (turn minus straight: mean, its standard error, how many
    networks it favours the turn on)."""
    made = [r for r in rows if r.get("turn_return_made") is not None]
    diff = np.array([r["turn_return_made"] - r["straight_return_made"] for r in made])

    def mean(key):
        values = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(values)) if values else None

    out = {
        "networks": len(rows),
        "drives_reaching_switch": sum(r["reached_switch"] for r in rows),
        "turn_made_corner": sum(r.get("turn_made_corner", 0) for r in rows),
        "straight_made_corner": sum(r.get("straight_made_corner", 0) for r in rows),
        "networks_with_a_corner_made": len(made),
    }
    for key in ROW_MEANS:
        out[key] = mean(key)
    if len(diff):
        out["return_gain_of_turning"] = {
            "mean": float(diff.mean()),
            "sem": float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else None,
            "favours_turn": int((diff > 0).sum()),
            "of": len(diff),
        }
    return out


ROW_MEANS = (
    "turn_return_made",
    "straight_return_made",
    "turn_return",
    "straight_return",
    "turn_reward_per_step",
    "straight_reward_per_step",
    "q_forward_at_switch",
    "q_best_at_switch",
    "agent_turns_right",
    "agent_forward",
    "q_forward_minus_right",
    "agent_q_excess_before",
    "agent_q_excess_after",
)
COLUMNS = (
    ("seed", "network", "{}"),
    ("reached_switch", "drives at the switch", "{}"),
    ("turn_made_corner", "turn: corner made", "{}"),
    ("turn_return_made", "return, turn (made)", "{:.2f}"),
    ("straight_return_made", "return, straight (same starts)", "{:.2f}"),
    ("turn_reward_per_step", f"reward/step, turn ({WINDOW} steps)", "{:.3f}"),
    ("straight_reward_per_step", f"reward/step, straight ({WINDOW} steps)", "{:.3f}"),
    ("straight_ended_in_window", "straight: ended by error", "{}"),
    ("q_forward_at_switch", "agent: Q(FORWARD) at the switch", "{:.2f}"),
    ("greedy_at_switch", "agent: greedy at the switch", "{}"),
    ("agent_turns_right", "agent: FORWARD RIGHT where the network turns", "{:.2f}"),
    ("q_forward_minus_right", "agent there: Q(FORWARD) - Q(FORWARD RIGHT)", "{:.2f}"),
    ("agent_made_corner", "agent's drives: corner made", "{}"),
    ("agent_q_excess_before", "agent's drives: Q - return, before the switch", "{:.2f}"),
    ("agent_q_excess_after", f"agent's drives: Q - return, {WINDOW} steps after", "{:.2f}"),
)


def markdown(summary: dict, rows: list[dict], discount: float, radius: float) -> str:
    header = [title for _, title, _ in COLUMNS]
    lines = [
        f"Predictive control (`turn`) and the same drive with FORWARD from the switch on "
        f"(`straight`: the first step within {radius} m of the first corner's waypoint), "
        f"from the sonar run's perturbed starts. Returns: discounted ({discount}) from the "
        "switch, the agents' reward; `(made)`: the starts where the turn drive made the "
        "first corner, and the straight drive from the same starts.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for r in rows:
        cells = []
        for key, _, fmt in COLUMNS:
            value = r.get(key)
            if isinstance(value, dict):  # counts by command: the nonzero ones
                value = ", ".join(f"{k} {n}" for k, n in value.items() if n)
            cells.append("–" if value is None else fmt.format(value))
        lines.append("| " + " | ".join(cells) + " |")
    gain = summary.get("return_gain_of_turning")
    lines.append("")
    lines.append(
        f"Corners made: turn {summary['turn_made_corner']}, straight "
        f"{summary['straight_made_corner']}, of {summary['drives_reaching_switch']} drives."
    )
    if gain:
        sem = "" if gain["sem"] is None else f" ± {gain['sem']:.2f}"
        lines.append(
            f"Return gained by turning where the turn made the corner: {gain['mean']:.2f}{sem} "
            f"(mean ± sem over networks), larger for {gain['favours_turn']} of {gain['of']}."
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = Parser(prog="python -m jaxloc.corner_payoff", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--agents",
        type=Path,
        default=Path("results/sonar_rl"),
        help="a finished sonar Q-learning run (default: results/sonar_rl)",
    )
    parser.add_argument(
        "--radius",
        type=float,
        default=RADIUS,
        help="m from the first corner's waypoint where the drives part (default %(default)s)",
    )
    parser.add_argument("--out", type=Path, help="default AGENTS/corner_payoff")
    parser.add_argument("--force", action="store_true", help="replace earlier results")
    from tqdm import tqdm

    started = time.perf_counter()
    try:  # every check before the drives
        args = parser.parse_args(argv)
        if not args.radius > 0:
            raise UsageError(f"--radius must be > 0, got {args.radius}")
        cfg = sonar_rl.check_finished_run(args.agents)
        sonar_sweep.check_finished_run(results.source_folder(cfg.source.results))
        out = (args.out or args.agents / "corner_payoff").resolve()
        check_analysis_folder(out, "payoff.json", args.force)
    except (ConfigError, UsageError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with tqdm(unit="network", desc="corner payoff", file=sys.stderr, mininterval=5) as bar:
        cfg, arrays, rows = analyse(args.agents, args.radius, progress=lambda: bar.update())
    summary = summarize(rows)
    discount = cfg.agent.discount
    results.atomic_write_json(
        out / "payoff.json",
        {
            "radius": args.radius,
            "window": WINDOW,
            "discount": discount,
            "summary": summary,
            "networks": rows,
        },
    )
    results.atomic_write_bytes(
        out / "payoff.md", markdown(summary, rows, discount, args.radius).encode()
    )
    results.atomic_write_npz(out / "steps.npz", **saved_steps(arrays))
    results.atomic_write_json(
        out / "provenance.json",
        results.provenance(
            "python -m jaxloc.corner_payoff "
            + shlex.join(argv if argv is not None else sys.argv[1:]),
            time.perf_counter() - started,
            source=results.source_run(args.agents.resolve()),
        ),
    )
    from jaxloc.plots.corner_payoff import plot_corner_payoff

    plot_corner_payoff(out)
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
