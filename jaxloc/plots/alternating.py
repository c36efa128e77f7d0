"""Figure of the alternating-sequence sweep (protocol §2) from its `metrics.npz`: squared
error and 1-step accuracy over training, one curve per horizon."""

from __future__ import annotations

from matplotlib.figure import Figure

from jaxloc.plots.common import (
    configs,
    draw_band,
    horizon_colours,
    new_figure,
    seed_note,
    seed_runs,
    unique,
)


def alternating_figure(arrays: dict) -> Figure:
    """Squared error (left) and 1-step accuracy (right) over training, one curve per horizon."""
    confs = configs(arrays)
    passes = arrays["passes"]
    colours = horizon_colours(unique(c["horizon"] for c in confs))
    several_hidden = len(unique(c["hidden"] for c in confs)) > 1

    fig = new_figure(10.0, 3.8)
    err_ax, acc_ax = fig.subplots(1, 2, sharex=True)
    order = sorted(range(len(confs)), key=lambda i: (confs[i]["horizon"], confs[i]["hidden"]))
    for cid in order:
        c = confs[cid]
        label = f"horizon {c['horizon']}" + (f", {c['hidden']} hidden" if several_hidden else "")
        style = dict(color=colours[c["horizon"]], linewidth=1.6, label=label)
        draw_band(err_ax, passes, seed_runs(arrays, cid, "error"), **style)
        draw_band(acc_ax, passes, seed_runs(arrays, cid, "accuracy_1step"), limits=(0, 1), **style)
    err_ax.set_title("squared prediction error", fontsize=10)
    err_ax.set_ylabel("mean squared error", fontsize=9)
    err_ax.set_ylim(bottom=0)
    acc_ax.set_title("1-step prediction accuracy (threshold 0.5)", fontsize=10)
    acc_ax.set_ylabel("accuracy", fontsize=9)
    acc_ax.set_ylim(0, 1.02)
    for ax in (err_ax, acc_ax):
        ax.set_xlabel("training passes", fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    err_ax.legend(fontsize=9)
    fig.suptitle(
        f"Alternating sequence (mean over {seed_note(arrays).replace('seed', 'trial')}, "
        "band = ± 1 std)",
        fontsize=11,
    )
    return fig


def alternating_figures(arrays: dict) -> dict[str, Figure]:
    return {"curves.png": alternating_figure(arrays)}
