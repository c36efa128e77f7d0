"""Figures of the grid-world sweep (protocol §3) from its `metrics.npz`: training curves,
predictive control over training and final errors per configuration."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from jaxloc.plots.common import (
    configs,
    draw_band,
    hidden_colours,
    legend_below,
    new_figure,
    no_data,
    plural,
    seed_note,
    seed_runs,
    unique,
)

ERROR_SETS = ("train", "test", "overlapping", "different")
ERROR_COLOURS = {
    "train": "black",
    "test": "tab:blue",
    "overlapping": "tab:orange",
    "different": "tab:red",
}
# Train and test errors often coincide: train is dashed and drawn last so both stay visible.
ERROR_STYLES = {"train": "--", "test": "-", "overlapping": "-", "different": "-"}
ERROR_DRAW_ORDER = ("test", "overlapping", "different", "train")
LOG_STYLES = ("-", "--", ":", "-.")


def training_curves_figure(arrays: dict) -> Figure:
    """Rows: (horizon, hidden); columns: training logs; four offline error curves each."""
    confs = configs(arrays)
    passes = arrays["passes"]
    rows = unique((c["horizon"], c["hidden"]) for c in confs)
    logs = unique(c["train_logs"] for c in confs)
    by_key = {(c["horizon"], c["hidden"], c["train_logs"]): i for i, c in enumerate(confs)}

    fig = new_figure(3.6 * len(logs) + 0.6, 2.1 * len(rows) + 1.0)
    axes = fig.subplots(len(rows), len(logs), sharex=True, squeeze=False)
    first_of_horizon: dict = {}
    for r, (horizon, hidden) in enumerate(rows):
        for c, n_logs in enumerate(logs):
            ax = axes[r, c]
            # Errors of 1-step and 10-step networks differ in scale: share y within a horizon.
            if horizon in first_of_horizon:
                ax.sharey(first_of_horizon[horizon])
            else:
                first_of_horizon[horizon] = ax
            ax.set_title(f"horizon {horizon}, {hidden} hidden, {plural(n_logs, 'log')}", fontsize=9)
            ax.grid(alpha=0.3)
            cid = by_key.get((horizon, hidden, n_logs))
            if cid is None:
                no_data(ax, "not in this sweep")
                continue
            if len(seed_runs(arrays, cid, "test")) == 0:
                no_data(ax)
                continue
            for name in ERROR_DRAW_ORDER:
                draw_band(
                    ax,
                    passes,
                    seed_runs(arrays, cid, name),
                    color=ERROR_COLOURS[name],
                    linestyle=ERROR_STYLES[name],
                    label=name,
                    linewidth=1.3,
                )
            if c == 0:
                ax.set_ylabel("mean pred. error", fontsize=9)
            if r == len(rows) - 1:
                ax.set_xlabel("training passes", fontsize=9)
    for ax in first_of_horizon.values():
        ax.set_ylim(bottom=0)
    for ax in axes.flat:
        ax.tick_params(labelsize=8)
        ax.label_outer()

    handles = [
        Line2D(
            [],
            [],
            color=ERROR_COLOURS[n],
            linestyle=ERROR_STYLES[n],
            linewidth=2,
            label=f"{n} set" if n != "train" else "training log(s)",
        )
        for n in ERROR_SETS
    ]
    # Below the panels: an 'outside upper' legend collides with the suptitle.
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncol=len(handles),
        fontsize=9,
        title="offline prediction error on",
        title_fontsize=9,
        frameon=False,
    )
    fig.suptitle(
        f"Grid world: training curves (mean over {seed_note(arrays)}, band = ± 1 std)", fontsize=11
    )
    return fig


def control_figure(arrays: dict) -> Figure:
    """Predictive control over training: distance (left), completion % (right), per horizon."""
    confs = configs(arrays)
    passes = arrays["passes"]
    horizons = unique(c["horizon"] for c in confs)
    colours = hidden_colours(unique(c["hidden"] for c in confs))
    logs = unique(c["train_logs"] for c in confs)
    styles = {n: LOG_STYLES[i % len(LOG_STYLES)] for i, n in enumerate(logs)}

    fig = new_figure(11.0, 3.0 * len(horizons) + 1.1)
    axes = fig.subplots(len(horizons), 2, sharex=True, squeeze=False)
    for r, horizon in enumerate(horizons):
        left, right = axes[r]
        for cid, c in enumerate(confs):
            if c["horizon"] != horizon:
                continue
            style = dict(
                color=colours[c["hidden"]], linestyle=styles[c["train_logs"]], linewidth=1.4
            )
            # Nine curves per panel: bands would hide each other, so means only.
            draw_band(left, passes, seed_runs(arrays, cid, "control_distance"), band=False, **style)
            draw_band(
                right,
                passes,
                100 * seed_runs(arrays, cid, "control_completion"),
                band=False,
                **style,
            )
        left.set_title(f"{horizon}-step networks: distance along the path", fontsize=10)
        right.set_title(f"{horizon}-step networks: attempts completing the path", fontsize=10)
        left.set_ylabel("furthest path index", fontsize=9)
        right.set_ylabel("completed (%)", fontsize=9)
        left.set_ylim(bottom=0)
        right.set_ylim(-3, 103)
        for ax in (left, right):
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("training passes", fontsize=9)

    handles = [
        Line2D([], [], color=col, linewidth=2, label=f"{h} hidden") for h, col in colours.items()
    ]
    handles += [
        Line2D([], [], color="0.3", linestyle=styles[n], linewidth=1.4, label=plural(n, "log"))
        for n in logs
    ]
    legend_below(fig, handles)
    fig.suptitle(
        f"Grid world: predictive control during training (mean over {seed_note(arrays)})",
        fontsize=11,
    )
    return fig


def final_errors_figure(arrays: dict) -> Figure:
    """Final test / overlapping / different error per configuration, mean ± std, per horizon."""
    confs = configs(arrays)
    horizons = unique(c["horizon"] for c in confs)
    sets = ("test", "overlapping", "different")
    offsets = np.linspace(-0.22, 0.22, len(sets))

    fig = new_figure(max(6.0, 0.55 * len(confs) + 2.5), 4.4)
    axes = fig.subplots(1, len(horizons), squeeze=False)[0]
    for ax, horizon in zip(axes, horizons, strict=True):
        ids = sorted(
            (cid for cid, c in enumerate(confs) if c["horizon"] == horizon),
            key=lambda cid: (confs[cid]["hidden"], confs[cid]["train_logs"]),
        )
        for k, name in enumerate(sets):
            for x, cid in enumerate(ids):
                runs = seed_runs(arrays, cid, name)
                if len(runs) == 0:
                    continue
                final = runs[:, -1]
                ax.errorbar(
                    x + offsets[k],
                    final.mean(),
                    yerr=final.std(),
                    fmt="o",
                    markersize=4.5,
                    capsize=2,
                    color=ERROR_COLOURS[name],
                )
        ax.set_xticks(range(len(ids)), [str(confs[cid]["train_logs"]) for cid in ids], fontsize=8)
        # Group the tick labels (log counts) by hidden size, with a label under each group.
        hiddens = [confs[cid]["hidden"] for cid in ids]
        for h in unique(hiddens):
            xs = [x for x, hh in enumerate(hiddens) if hh == h]
            ax.annotate(
                f"{h} hidden",
                xy=(np.mean(xs), 0),
                xycoords=("data", "axes fraction"),
                xytext=(0, -26),
                textcoords="offset points",
                ha="center",
                fontsize=9,
            )
            if xs[0] > 0:
                ax.axvline(xs[0] - 0.5, color="0.8", linewidth=0.8)
        ax.set_xlim(-0.6, len(ids) - 0.4)
        ax.set_ylim(bottom=0)
        ax.set_xlabel("training logs", fontsize=9, labelpad=18)
        ax.set_ylabel("final mean pred. error", fontsize=9)
        ax.set_title(f"{horizon}-step networks", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
        ax.tick_params(axis="y", labelsize=8)
    handles = [
        Line2D([], [], color=ERROR_COLOURS[n], marker="o", linestyle="none", label=f"{n} set")
        for n in sets
    ]
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncol=len(sets),
        fontsize=9,
        frameon=False,
        title="final offline prediction error on",
        title_fontsize=9,
    )
    fig.suptitle(
        f"Grid world: final errors after {int(arrays['passes'][-1])} passes "
        f"(mean ± std over {seed_note(arrays)})",
        fontsize=11,
    )
    return fig


def grid_world_figures(arrays: dict) -> dict[str, Figure]:
    return {
        "training_curves.png": training_curves_figure(arrays),
        "control.png": control_figure(arrays),
        "final_errors.png": final_errors_figure(arrays),
    }
