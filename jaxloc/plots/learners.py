"""Figures of the learner sweeps: for the grid world (`grid_world_ppo`, `grid_world_dqn`),
greedy distance and completion against the environment steps each agent has trained on,
with the predictive control of the source run's networks; for the sonar robot
(`sonar_ppo`, `sonar_dqn`), the first corner made from the perturbed starts, with replay
and predictive control from the same starts; and `comparison_figure` and
`sonar_comparison_figure`, the learners of one world side by side
(`python -m jaxloc.learner_comparison`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from jaxloc.plots.common import (
    configs,
    draw_band,
    legend_below,
    new_figure,
    no_data,
    plural,
    seed_note,
    seed_runs,
    unique,
)
from jaxloc.plots.grid_world_rl import source_control
from jaxloc.runtime import results

TITLES = {
    "grid_world_ppo": "PPO",
    "grid_world_dqn": "DQN",
    "grid_world_imitation": "imitation",
    "grid_world_anchored": "anchored PPO",
    "sonar_ppo": "PPO",
    "sonar_dqn": "DQN",
}
# What each learner learns from, in its figure's title.
SIGNAL = {"imitation": "the teacher's commands"}


def learner_figure(arrays: dict, folder: Path, title: str) -> Figure:
    """One column per hidden size, one curve per training-log count: greedy distance
    (top) and completion % (bottom) against environment steps (against updates for a
    learner that takes none); dashed: predictive control of the same networks."""
    confs = configs(arrays)
    hiddens = unique(c["hidden"] for c in confs)
    logs = unique(c["train_logs"] for c in confs)
    colours = dict(zip(logs, ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=False))
    control = source_control(folder)
    steps_known = "env_steps" in [str(n) for n in arrays["metric_names"]]

    fig = new_figure(4.0 * len(hiddens) + 1.0, 6.4)
    axes = fig.subplots(2, len(hiddens), sharex=True, sharey="row", squeeze=False)
    for col, hidden in enumerate(hiddens):
        top, bottom = axes[:, col]
        for cid, c in enumerate(confs):
            if c["hidden"] != hidden:
                continue
            colour = colours.get(c["train_logs"], "0.3")
            steps = (
                seed_runs(arrays, cid, "env_steps").mean(axis=0)
                if steps_known
                else np.asarray(arrays["passes"], np.float64)
            )
            draw_band(top, steps, seed_runs(arrays, cid, "distance"), color=colour)
            completion = 100 * seed_runs(arrays, cid, "completion")
            draw_band(bottom, steps, completion, limits=(0, 100), color=colour)
            ref = None if control is None else control.get((hidden, c["train_logs"], c["horizon"]))
            if ref is not None:
                top.axhline(ref["distance"], color=colour, linestyle="--", linewidth=1)
                bottom.axhline(100 * ref["completion"], color=colour, linestyle="--", linewidth=1)
        top.set_title(f"{hidden} hidden units", fontsize=10)
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
        xlabel = "environment steps per agent" if steps_known else "updates (no environment step)"
        bottom.set_xlabel(xlabel, fontsize=9)
    axes[0, 0].set_ylabel("greedy distance along the path (cells)", fontsize=9)
    axes[1, 0].set_ylabel("greedy attempts completing it (%)", fontsize=9)
    axes[0, 0].set_ylim(bottom=0)
    axes[1, 0].set_ylim(-3, 103)
    handles = [
        Line2D([], [], color=col, linewidth=2, label=plural(n, "training log"))
        for n, col in colours.items()
    ]
    if control is not None:
        handles.append(
            Line2D([], [], color="0.3", linestyle="--", linewidth=1, label="predictive control")
        )
    legend_below(fig, handles)
    fig.suptitle(
        f"Grid world: {title} from {SIGNAL.get(title, 'prediction error')} "
        f"(mean ± std over {seed_note(arrays)})",
        fontsize=11,
    )
    return fig


def sonar_source_control(folder: Path) -> dict | None:
    """The fraction of the sonar run's perturbed starts from which replay and predictive
    control made the first corner (mean over its networks); None when that run's
    `control.json` is not at hand."""
    try:
        cfg = json.loads((folder / "config.json").read_text())
        source = results.source_folder(cfg["source"]["results"])
        control = json.loads((source / "control.json").read_text())
        starts, per_seed = control["starts"], control["per_seed"]
    except (OSError, KeyError, ValueError):
        return None
    return {
        method: 1 - np.mean([s[f"{prefix}_first_corner_missed"] for s in per_seed]) / starts
        for method, prefix in (("replay", "replay"), ("predictive control", "predictive"))
    }


# The sonar run's own methods, in every sonar figure.
REFERENCE_COLOURS = {"replay": "tab:gray", "predictive control": "tab:purple"}


def sonar_learner_figure(arrays: dict, folder: Path, title: str) -> Figure:
    """The first corner made from the sonar run's perturbed starts (%, top) and the
    route's marks passed (bottom) against environment steps: one thin line per agent,
    their mean bold; dashed: replay and predictive control from the same starts."""
    control = sonar_source_control(folder)
    fig = new_figure(6.0, 6.4)
    top, bottom = fig.subplots(2, 1, sharex=True)
    steps = seed_runs(arrays, 0, "env_steps").mean(axis=0)
    for ax, metric, scale in ((top, "first_corner", 100), (bottom, "distance", 1)):
        runs = scale * seed_runs(arrays, 0, metric)
        for run in runs:
            ax.plot(steps, run, color="tab:orange", linewidth=0.6, alpha=0.4)
        ax.plot(steps, runs.mean(axis=0), color="tab:orange", linewidth=2)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    if control is not None:
        for method, colour in REFERENCE_COLOURS.items():
            top.axhline(100 * control[method], color=colour, linestyle="--", linewidth=1)
    top.set_ylabel("greedy drives past the first corner (%)", fontsize=9)
    bottom.set_ylabel("route marks passed", fontsize=9)
    bottom.set_xlabel("environment steps per agent", fontsize=9)
    top.set_ylim(-3, 103)
    bottom.set_ylim(bottom=0)
    handles = [
        Line2D([], [], color="tab:orange", linewidth=2, label=f"{title}, mean of the agents")
    ]
    if control is not None:
        handles += [
            Line2D([], [], color=c, linestyle="--", linewidth=1, label=f"{m} (sonar run)")
            for m, c in REFERENCE_COLOURS.items()
        ]
    legend_below(fig, handles)
    fig.suptitle(f"Sonar robot: {title} from prediction error ({seed_note(arrays)})", fontsize=11)
    return fig


def learner_figures(name: str):
    """The `PLOTTERS` entry of learner sweep `name`."""

    draw = sonar_learner_figure if name.startswith("sonar_") else learner_figure

    def figures(arrays: dict, folder: Path) -> dict[str, Figure]:
        file = f"{name.rpartition('_')[2]}.png"
        return {file: draw(arrays, folder, TITLES[name])}

    return figures


METHOD_COLOURS = {
    "Q-learning": "tab:blue",
    "PPO": "tab:orange",
    "DQN": "tab:green",
    "imitation": "tab:red",
}


def comparison_figure(series: dict, references: dict) -> Figure:
    """Greedy completion % against environment steps per agent, one panel per hidden size
    (columns) and training-log count (rows); a band per learner over seeds, dashed:
    predictive control of the same networks; dotted: the final completion of a learner
    that takes no environment step (imitation). `series`: `{learner: {(hidden, logs, horizon,
    seed): {"steps", "completion", ...}}}`; `references`: `{key: {"predictive control":
    {"completion", ...}}}`."""
    keys = sorted(set.intersection(*(set(s) for s in series.values())))
    hiddens, logs = unique(k[0] for k in keys), unique(k[1] for k in keys)
    fig = new_figure(3.6 * len(hiddens) + 1.0, 2.8 * len(logs) + 1.0)
    axes = fig.subplots(len(logs), len(hiddens), sharex=True, sharey=True, squeeze=False)
    for row, n_logs in enumerate(logs):
        for col, hidden in enumerate(hiddens):
            ax = axes[row, col]
            chosen = [k for k in keys if k[:2] == (hidden, n_logs)]
            ax.set_title(f"{hidden} hidden, {plural(n_logs, 'log')}", fontsize=9)
            if not chosen:
                no_data(ax, "not run")
                continue
            for method, table in series.items():
                steps = np.mean([table[k]["steps"] for k in chosen], axis=0)
                runs = 100 * np.array([table[k]["completion"] for k in chosen])
                colour = METHOD_COLOURS.get(method)
                if not steps.any():
                    ax.axhline(runs[:, -1].mean(), color=colour, linestyle=":", linewidth=1.5)
                else:
                    draw_band(ax, steps, runs, limits=(0, 100), color=colour)
            if all(k in references for k in chosen):
                for method in references[chosen[0]]:
                    level = np.mean([references[k][method]["completion"] for k in chosen])
                    ax.axhline(100 * level, color="0.3", linestyle="--", linewidth=1)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
        axes[row, 0].set_ylabel("greedy completion (%)", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("environment steps per agent", fontsize=9)
    axes[0, 0].set_ylim(-3, 103)
    handles = [Line2D([], [], color=METHOD_COLOURS.get(m), linewidth=2, label=m) for m in series]
    for method in references[keys[0]] if keys and keys[0] in references else ():
        handles.append(Line2D([], [], color="0.3", linestyle="--", linewidth=1, label=method))
    legend_below(fig, handles)
    fig.suptitle(
        "Grid world: learners on the anticipation networks (mean ± std over seeds)",
        fontsize=11,
    )
    return fig


def sonar_comparison_figure(series: dict, references: dict) -> Figure:
    """Greedy drives past the first corner (% of the perturbed starts) against
    environment steps per agent: a band per learner over its agents (a point with an
    error bar for one evaluation), dashed: replay and predictive control of the same
    networks. `series` and `references` as for `comparison_figure`, with
    `"first_corner"`."""
    keys = sorted(set.intersection(*(set(s) for s in series.values())))
    fig = new_figure(6.4, 4.6)
    ax = fig.subplots()
    for method, table in series.items():
        steps = np.mean([table[k]["steps"] for k in keys], axis=0)
        runs = 100 * np.array([table[k]["first_corner"] for k in keys])
        colour = METHOD_COLOURS.get(method)
        if len(steps) == 1:
            ax.errorbar(steps, runs.mean(axis=0), yerr=runs.std(axis=0), color=colour, marker="o")
        else:
            draw_band(ax, steps, runs, limits=(0, 100), color=colour)
    handles = [Line2D([], [], color=METHOD_COLOURS.get(m), linewidth=2, label=m) for m in series]
    if keys and all(k in references for k in keys):
        for method in references[keys[0]]:
            colour = REFERENCE_COLOURS.get(method, "0.3")
            level = 100 * np.mean([references[k][method]["first_corner"] for k in keys])
            ax.axhline(level, color=colour, linestyle="--", linewidth=1)
            handles.append(Line2D([], [], color=colour, linestyle="--", linewidth=1, label=method))
    ax.set_xscale("log")  # the learners' budgets differ tenfold
    ax.set_xlabel("environment steps per agent", fontsize=9)
    ax.set_ylabel("greedy drives past the first corner (%)", fontsize=9)
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=8)
    legend_below(fig, handles)
    fig.suptitle(
        "Sonar robot: learners on the prediction-error reward\n"
        f"(mean ± std over {plural(len(keys), 'network')})",
        fontsize=10,
    )
    return fig
