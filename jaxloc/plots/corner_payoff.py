"""Figure of `python -m jaxloc.corner_payoff` from its `steps.npz` and `payoff.json`
(matplotlib on the Agg canvas, no JAX): `plot_corner_payoff(folder)` writes
`folder/figures/payoff.png` and returns its path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from jaxloc.plots.common import new_figure, no_data, save_figures

AFTER = 200  # steps after the switch drawn


def aligned(values: np.ndarray, switch: np.ndarray, steps: int) -> np.ndarray:
    """Rows of `values [N, T]` from their `switch [N]` on, `[N, steps]`, NaN past `T`."""
    out = np.full((values.shape[0], steps), np.nan)
    for i, (row, s) in enumerate(zip(values, switch, strict=True)):
        part = row[s : s + steps]
        out[i, : len(part)] = part
    return out


def payoff_figure(steps: dict, payoff: dict):
    """Left: the reward per step after the switch, mean over the drives; right: per
    network, the discounted return from the switch of both drives where the turn made
    the corner, and the agent's Q(FORWARD) there."""
    fig = new_figure(11.0, 4.8)
    left, right = fig.subplots(1, 2)
    n_steps = steps["turn_reward"].shape[-1]
    switch = steps["turn_switch"].reshape(-1)
    reached = switch < n_steps
    made = (steps["turn_distance"].max(axis=-1) >= 1).reshape(-1) & reached
    missed = reached & ~made
    t = np.arange(AFTER)
    lines = (
        ("turn", made, "tab:blue", "-", "predictive control, corner made"),
        ("straight", made, "tab:orange", "-", "FORWARD from the switch (same starts)"),
        ("turn", missed, "tab:blue", ":", "predictive control, corner missed"),
    )
    handles = []
    for name, rows, colour, style, label in lines:
        if not rows.any():
            continue
        rewards = steps[f"{name}_reward"].reshape(-1, n_steps)[rows]
        mean = np.nanmean(aligned(rewards, switch[rows], AFTER), axis=0)
        left.plot(t, mean, color=colour, linestyle=style, linewidth=1.2)
        handles.append(
            Line2D([], [], color=colour, linestyle=style, label=f"{label} ({rows.sum()})")
        )
    left.set_xlabel("steps after the switch")
    left.set_ylabel("reward per step (mean over drives)")
    left.set_ylim(-0.02, 1.05)
    left.set_title("what the reward pays after the switch", fontsize=10)

    rows = [r for r in payoff["networks"] if r.get("turn_return_made") is not None]
    if rows:
        x = np.arange(len(rows))
        turn = [r["turn_return_made"] for r in rows]
        straight = [r["straight_return_made"] for r in rows]
        right.bar(x - 0.2, turn, 0.4, color="tab:blue")
        right.bar(x + 0.2, straight, 0.4, color="tab:orange")
        right.plot(x, [r["q_forward_at_switch"] for r in rows], "kx", markersize=7)
        right.set_xticks(x, [str(r["seed"]) for r in rows])
        handles.append(
            Line2D(
                [], [], color="k", marker="x", linestyle="", label="agent: Q(FORWARD) at the switch"
            )
        )
    else:
        no_data(right, "no drive made the corner")
    right.set_xlabel("network (seed)")
    right.set_ylabel(f"return from the switch (discount {payoff['discount']})")
    right.set_title("discounted return where the turn made the corner", fontsize=10)
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=9, frameon=False)
    return fig


def plot_corner_payoff(folder: Path) -> list[Path]:
    folder = Path(folder)
    payoff = json.loads((folder / "payoff.json").read_text())
    with np.load(folder / "steps.npz") as f:
        steps = {k: f[k] for k in f.files}
    return save_figures({"payoff.png": payoff_figure(steps, payoff)}, folder / "figures")
