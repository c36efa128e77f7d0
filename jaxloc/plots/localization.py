"""Figures of `python -m jaxloc.localization` from its `steps.npz` and `probe.json`
(matplotlib on the Agg canvas, no JAX): `plot_localization(folder)` writes
`folder/figures/*.png` and returns their paths."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from jaxloc.plots.common import horizon_colours, legend_below, new_figure, plural, save_figures

PATH_TITLES = {
    "original": "original",
    "overlapping": "overlapping",
    "different": "different",
    "cross": "cross",
    "long_down": "long down",
    "comb": "comb",
}
UNIT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def turn_steps(steps: dict) -> np.ndarray:
    """Steps at which the teacher reaches each turn cell of the original path."""
    index, n = steps["index"], int(steps["length"])
    return np.array([np.argmax(index[:n] >= turn) for turn in steps["turns"]])


def mark_turns(ax, steps: dict, label: bool) -> None:
    for i, step in enumerate(turn_steps(steps)):
        ax.axvline(
            step,
            color="0.6",
            linewidth=0.8,
            linestyle=":",
            label="turn" if label and i == 0 else None,
        )


def offline_figure(steps: dict):
    n = int(steps["length"])
    horizon = int(steps["horizon"])
    t = np.arange(n)
    fig = new_figure(10.0, 7.5)
    top, middle, bottom = fig.subplots(3, 1, sharex=True)
    top.plot(t, steps["offline_1step_net"][:n], color="black", linewidth=1)
    top.set_title("1-step network: offline error", fontsize=10)
    middle.plot(t, steps["first_term_of_long_net"][:n], color="black", linewidth=1)
    middle.set_title(f"1-step part of the {horizon}-step network: |x_i - P[i-1, 0]|^2", fontsize=10)
    colours = horizon_colours(list(range(1, horizon + 1)))
    bottom.stackplot(
        t, steps["offline_terms"][:n].T, colors=[colours[j] for j in colours], linewidth=0
    )
    bottom.set_title(
        f"{horizon}-step network: offline error, shaded by each horizon's share (dark: j = 1)",
        fontsize=10,
    )
    for i, ax in enumerate((top, middle, bottom)):
        mark_turns(ax, steps, label=i == 0)
        ax.set_ylabel("error", fontsize=9)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    top.legend(fontsize=8, loc="upper right")
    bottom.set_xlabel("step along a held-out log of the original path", fontsize=9)
    fig.suptitle(f"Offline prediction error per step ({pictured(steps)})", fontsize=11)
    return fig


def pictured(steps: dict) -> str:
    """Which networks the traces are of, as `python -m jaxloc.localization` chose them."""
    return (
        f"seed {int(steps['seed'])}, {int(steps['hidden'])} hidden units, "
        f"{plural(int(steps['train_logs']), 'training log')}"
    )


def online_figure(steps: dict):
    fig = new_figure(10.0, 7.5)
    axes = fig.subplots(3, 1, sharex=True, sharey=True)
    for ax, name in zip(axes, ("test", "overlapping", "different")):
        n = int(steps[f"length_{name}"])
        ax.plot(np.arange(n), steps[f"online_{name}"][:n], color="black", linewidth=1)
        title = "original path (held-out log)" if name == "test" else f"{name} path"
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        ax.set_ylabel("online error", fontsize=9)
    axes[0].set_ylim(bottom=0)
    mark_turns(axes[0], steps, label=True)
    axes[1].axvline(
        int(steps["overlap_leaves_at"]),
        color="tab:red",
        linewidth=1.2,
        label="leaves the original path",
    )
    for ax in axes[:2]:
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("step", fontsize=9)
    fig.suptitle(
        f"Online prediction error per step ({int(steps['horizon'])}-step network, "
        f"{pictured(steps)})",
        fontsize=11,
    )
    return fig


def hidden_figure(steps: dict):
    units, scores = steps["units"], steps["unit_scores"]
    fig = new_figure(12.0, 6.5)
    axes = fig.subplots(2, 3, sharey=True).ravel()
    for ax, name in zip(axes, [str(p) for p in steps["paths"]]):
        n = int(steps[f"length_path_{name}"])
        for k in range(len(units)):
            ax.plot(
                np.arange(n),
                steps[f"hidden_{name}"][:n, k],
                color=UNIT_COLOURS[k % len(UNIT_COLOURS)],
                linewidth=1,
            )
        ax.set_title(f"{PATH_TITLES.get(name, name)} path", fontsize=10)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes[3:]:
        ax.set_xlabel("step", fontsize=9)
    handles = [
        Line2D(
            [],
            [],
            color=UNIT_COLOURS[k % len(UNIT_COLOURS)],
            linewidth=2,
            label=f"unit {int(u)} (score {s:.3f})",
        )
        for k, (u, s) in enumerate(zip(units, scores))
    ]
    legend_below(fig, handles)
    fig.suptitle(
        f"Hidden units with the highest position score (correlation ratio over the "
        f"held-out logs), {int(steps['horizon'])}-step network, {pictured(steps)}",
        fontsize=11,
    )
    return fig


def probe_figure(table: list[dict]):
    horizons = sorted({e["horizon"] for e in table})
    hiddens = sorted({e["hidden"] for e in table})
    logs = sorted({e["train_logs"] for e in table})
    fig = new_figure(10.0, 4.2)
    axes = fig.subplots(1, len(horizons), sharey=True, squeeze=False)[0]
    width = 0.8 / len(logs)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for ax, horizon in zip(axes, horizons):
        for k, n in enumerate(logs):
            entries = [
                next(
                    e
                    for e in table
                    if (e["horizon"], e["hidden"], e["train_logs"]) == (horizon, h, n)
                )
                for h in hiddens
            ]
            x = np.arange(len(hiddens)) + (k - (len(logs) - 1) / 2) * width
            ax.bar(
                x,
                [e["probe_r2"]["mean"] for e in entries],
                width,
                yerr=[e["probe_r2"]["std"] for e in entries],
                capsize=2,
                color=colours[k % len(colours)],
                label=plural(n, "training log"),
            )
            ax.scatter(
                x,
                [e["input_probe_r2"]["mean"] for e in entries],
                marker="_",
                s=120,
                color="black",
                zorder=3,
                label="same probe on the raw input" if k == 0 else None,
            )
        ax.set_xticks(np.arange(len(hiddens)), [f"{h} hidden" for h in hiddens], fontsize=9)
        ax.set_title(f"{horizon}-step networks", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
        ax.tick_params(labelsize=8)
    axes[0].set_ylabel("probe R^2 on held-out logs", fontsize=9)
    axes[0].set_ylim(0, 1)
    axes[0].legend(fontsize=8, loc="upper left")
    fig.suptitle(
        "Linear probe from the hidden layer to the position along the path (mean ± std over seeds)",
        fontsize=11,
    )
    return fig


def plot_localization(folder) -> list[Path]:
    folder = Path(folder)
    with np.load(folder / "steps.npz") as f:
        steps = {k: f[k] for k in f.files}
    table = json.loads((folder / "probe.json").read_text())["configurations"]
    figures = {
        "offline_per_step.png": offline_figure(steps),
        "online_per_step.png": online_figure(steps),
        "hidden_units.png": hidden_figure(steps),
        "probe.png": probe_figure(table),
    }
    return save_figures(figures, folder / "figures")
