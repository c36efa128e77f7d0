"""Figure of the grid-world Q-learning sweep (protocol §3) from its `metrics.npz`, with the
predictive control of the grid-world run its networks come from, when that run is at hand."""

from __future__ import annotations

import json
from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from jaxloc.plots.common import (
    configs,
    draw_band,
    legend_below,
    new_figure,
    plural,
    seed_note,
    seed_runs,
    unique,
)
from jaxloc.runtime import results


def source_control(folder: Path) -> dict | None:
    """Final predictive-control distance and completion of the grid-world run an RL run
    learned from, per (hidden, train_logs, horizon); None when that run is not at hand."""
    try:
        cfg = json.loads((folder / "config.json").read_text())
        arrays = results.load_metrics(results.source_folder(cfg["source"]["results"]))
    except (OSError, KeyError, ValueError):
        return None
    out = {}
    for cid, c in enumerate(configs(arrays)):
        key = (c["hidden"], c["train_logs"], c["horizon"])
        out[key] = {
            m: seed_runs(arrays, cid, f"control_{m}")[:, -1].mean()
            for m in ("distance", "completion")
        }
    return out


def rl_figure(arrays: dict, folder: Path) -> Figure:
    """Per epoch: distance along the path (top), cells moved (protocol §3's "distance
    travelled", middle) and completion % (bottom); one column per hidden size, one curve
    per training-log count; dashed: predictive control of the same networks."""
    confs = configs(arrays)
    episodes = arrays["passes"]
    hiddens = unique(c["hidden"] for c in confs)
    logs = unique(c["train_logs"] for c in confs)
    colours = dict(zip(logs, ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=False))
    control = source_control(folder)
    try:
        schedule = json.loads((folder / "config.json").read_text())["schedule"]
        greedy_from = schedule["training_episodes"]
    except (OSError, KeyError, ValueError):
        greedy_from = None

    fig = new_figure(4.0 * len(hiddens) + 1.0, 8.8)
    axes = fig.subplots(3, len(hiddens), sharex=True, sharey="row", squeeze=False)
    for col, hidden in enumerate(hiddens):
        top, middle, bottom = axes[:, col]
        for cid, c in enumerate(confs):
            if c["hidden"] != hidden:
                continue
            colour = colours.get(c["train_logs"], "0.3")
            draw_band(
                top, episodes, seed_runs(arrays, cid, "distance"), color=colour, linewidth=1.3
            )
            draw_band(
                middle, episodes, seed_runs(arrays, cid, "moved"), color=colour, linewidth=1.3
            )
            draw_band(
                bottom,
                episodes,
                100 * seed_runs(arrays, cid, "completion"),
                limits=(0, 100),
                color=colour,
                linewidth=1.3,
            )
            if control is not None:
                ref = control.get((c["hidden"], c["train_logs"], c["horizon"]))
                if ref is not None:
                    top.axhline(ref["distance"], color=colour, linestyle="--", linewidth=1)
                    bottom.axhline(
                        100 * ref["completion"], color=colour, linestyle="--", linewidth=1
                    )
        top.set_title(f"{hidden} hidden units", fontsize=10)
        for ax in (top, middle, bottom):
            if greedy_from is not None:
                ax.axvline(greedy_from, color="0.5", linewidth=0.8, linestyle=":")
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
        bottom.set_xlabel("episodes", fontsize=9)
    axes[0, 0].set_ylabel("distance along the path (cells)", fontsize=9)
    axes[1, 0].set_ylabel("cells moved", fontsize=9)
    axes[2, 0].set_ylabel("episodes completing the path (%)", fontsize=9)
    axes[2, 0].set_ylim(-3, 103)
    axes[0, 0].set_ylim(bottom=0)
    axes[1, 0].set_ylim(bottom=0)
    handles = [
        Line2D([], [], color=col, linewidth=2, label=plural(n, "training log"))
        for n, col in colours.items()
    ]
    if control is not None:
        handles.append(
            Line2D(
                [],
                [],
                color="0.3",
                linestyle="--",
                linewidth=1,
                label="predictive control, same networks",
            )
        )
    if greedy_from is not None:
        handles.append(
            Line2D([], [], color="0.5", linestyle=":", linewidth=0.8, label="greedy from here")
        )
    legend_below(fig, handles)
    fig.suptitle(
        "Grid world: Q-learning from prediction error, per epoch "
        f"(mean ± std over {seed_note(arrays)})",
        fontsize=11,
    )
    return fig


def grid_world_rl_figures(arrays: dict, folder: Path) -> dict[str, Figure]:
    return {"q_learning.png": rl_figure(arrays, folder)}
