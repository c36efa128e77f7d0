"""Figures of the sonar sweep (protocol §4) from its `metrics.npz` and `control.npz`
and of the sonar_rl sweep from its `metrics.npz` and `greedy.npz` (matplotlib on the Agg
canvas, no JAX). Registered in `jaxloc.plots.PLOTTERS`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from jaxloc.plots.common import configs, draw_band, new_figure, seed_note, seed_runs, unique
from jaxloc.plots.hospital import ROUTE_COLOURS, draw_map

ROUTES = ("training", "overlapping", "different")
SET_COLOURS = {
    "train": ROUTE_COLOURS["training"],
    "overlapping": ROUTE_COLOURS["overlapping"],
    "different": ROUTE_COLOURS["different"],
}


def load_control(folder: Path) -> dict:
    with np.load(Path(folder) / "control.npz") as f:
        return {k: f[k] for k in f.files}


def teacher_paths(control: dict) -> dict:
    """The teacher's drive (first `len` positions) per route, from `control.npz`."""
    return {r: control[f"{r}_poses"][: int(control[f"{r}_len"]), :2] for r in ROUTES}


def map_figure(control: dict) -> Figure:
    fig = new_figure(12.0, 6.4)
    routes = {r: control[f"route_{r}"] for r in ROUTES}
    draw_map(
        fig.add_subplot(),
        control["walls"],
        routes,
        teacher_paths(control),
        title="Simulated hospital: the three routes and the teacher's drives",
    )
    return fig


def training_figure(arrays: dict) -> Figure:
    confs = configs(arrays)
    horizons = unique(c["horizon"] for c in confs)
    hiddens = unique(c["hidden"] for c in confs)
    passes = arrays["passes"]
    fig = new_figure(3.6 * len(hiddens) + 1.0, 2.9 * len(horizons) + 1.0)
    axes = fig.subplots(len(horizons), len(hiddens), sharex=True, squeeze=False)
    for cid, c in enumerate(confs):
        ax = axes[horizons.index(c["horizon"]), hiddens.index(c["hidden"])]
        for name, colour in SET_COLOURS.items():
            draw_band(
                ax,
                passes,
                seed_runs(arrays, cid, name),
                color=colour,
                linewidth=1.3,
                linestyle="--" if name == "train" else "-",
            )
        ax.set_title(f"{c['horizon']}-step, {c['hidden']} hidden", fontsize=10)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("training passes", fontsize=9)
    for ax in axes[:, 0]:
        ax.set_ylabel("offline error", fontsize=9)
    handles = [
        Line2D(
            [],
            [],
            color=col,
            linewidth=2,
            linestyle="--" if n == "train" else "-",
            label=f"{n} log",
        )
        for n, col in SET_COLOURS.items()
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    fig.suptitle(f"Sonar: anticipation training (mean ± std over {seed_note(arrays)})", fontsize=11)
    return fig


def abstraction_figure(control: dict) -> Figure:
    curve = control["abstraction_curve"]
    every = int(control["abstraction_eval_every"])
    fig = new_figure(6.0, 3.6)
    ax = fig.subplots()
    ax.plot(every * np.arange(1, len(curve) + 1), curve, color="black", linewidth=1.2)
    ax.set_xlabel("passes over the training log", fontsize=9)
    ax.set_ylabel("reconstruction error per sample", fontsize=9)
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.set_title("Abstraction autoencoder 16-8-16: training error", fontsize=10)
    return fig


def per_step_figure(control: dict, network: dict) -> Figure:
    """Offline error on the training route and online error on all three (seed 0)."""
    fig = new_figure(10.0, 8.5)
    axes = fig.subplots(4, 1, sharex=True)
    n = int(control["training_len"])
    axes[0].plot(np.arange(n), control["offline_training"][0, :n], color="black", linewidth=1)
    axes[0].set_title("offline error along the training route", fontsize=10)
    for ax, route in zip(axes[1:], ROUTES):
        n = int(control[f"{route}_len"])
        totals = control[f"online_{route}"].sum(axis=1)
        ax.plot(
            np.arange(n), control[f"online_{route}"][0, :n], color=ROUTE_COLOURS[route], linewidth=1
        )
        ax.set_title(
            f"online error, {route} route: total {totals[0]:.1f} (mean over "
            f"{len(totals)} networks {totals.mean():.1f} ± {totals.std():.1f})",
            fontsize=10,
        )
    for ax in axes:
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        ax.set_ylabel("error", fontsize=9)
    axes[-1].set_xlabel("step (0.1 s)", fontsize=9)
    fig.suptitle(
        f"Sonar: per-step prediction error of the {network['horizon']}-step, "
        f"{network['hidden']}-hidden network (seed 0)",
        fontsize=11,
    )
    return fig


def went_straight(counts: dict, prefix: str = "") -> str:
    """How many drives went straight on at the first corner, as a title's addition, for
    a summary entry that counts them (earlier runs did not); else nothing."""
    n = counts.get(f"{prefix}first_corner_went_straight")
    return "" if n is None else f" ({n} went straight)"


def control_figure(control: dict, summary: dict) -> Figure:
    """Trajectories of seed 0's network from every perturbed start, per method."""
    fig = new_figure(12.0, 11.0)
    axes = fig.subplots(2, 1)
    routes = {"training": control["route_training"]}
    seed0 = summary["per_seed"][0]
    for ax, method, label in zip(
        axes,
        ("replay", "predictive"),
        (
            "open-loop replay of the logged commands",
            f"predictive control (lookahead {summary['lookahead']})",
        ),
    ):
        poses, collided = control[f"{method}_poses"][0], control[f"{method}_collided"][0]
        title = (
            f"{label}: {seed0[f'{method}_arrivals']}/{summary['starts']} arrive, "
            f"{seed0[f'{method}_runs_with_collisions']} runs collide "
            f"({seed0[f'{method}_collisions']} collision steps), first corner missed "
            f"{seed0[f'{method}_first_corner_missed']} times"
            f"{went_straight(seed0, f'{method}_')}"
        )
        draw_map(
            ax,
            control["walls"],
            routes,
            {"training": list(poses[..., :2])},
            collisions={"training": poses[collided][:, :2]},
            title=title,
            legend=ax is axes[-1],
        )
        ax.plot(
            control["starts"][:, 0],
            control["starts"][:, 1],
            ls="none",
            marker=".",
            color="black",
            ms=3,
        )
    fig.suptitle(
        f"Sonar control from {summary['starts']} perturbed starts (network of seed 0)", fontsize=11
    )
    return fig


def sonar_figures(arrays: dict, folder: Path) -> dict[str, Figure]:
    figures = {"training_curves.png": training_figure(arrays)}
    folder = Path(folder)
    if (folder / "control.npz").is_file():
        control = load_control(folder)
        summary = json.loads((folder / "control.json").read_text())
        figures.update(
            {
                "map.png": map_figure(control),
                "abstraction.png": abstraction_figure(control),
                "per_step.png": per_step_figure(control, summary["network"]),
                "control.png": control_figure(control, summary),
            }
        )
    return figures


def rl_training_figure(arrays: dict) -> Figure:
    episodes = arrays["passes"]
    fig = new_figure(10.0, 4.0)
    left, right = fig.subplots(1, 2)
    draw_band(left, episodes, seed_runs(arrays, 0, "steps"), color="black", linewidth=1.3)
    draw_band(
        right,
        episodes,
        100 * seed_runs(arrays, 0, "arrived"),
        limits=(0, 100),
        color="tab:blue",
        linewidth=1.3,
    )
    left.set_ylabel("episode length (steps)", fontsize=9)
    right.set_ylabel("episodes reaching the destination (%)", fontsize=9)
    left.set_ylim(bottom=0)
    right.set_ylim(-3, 103)
    for ax in (left, right):
        ax.set_xlabel("episodes", fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    fig.suptitle(
        f"Sonar: Q-learning from prediction error, per epoch (mean ± std over "
        f"{seed_note(arrays).replace('seed', 'run')})",
        fontsize=11,
    )
    return fig


def greedy_figure(greedy: dict, summary: dict) -> Figure:
    """Greedy trajectories from every perturbed start, of the agent whose drives last
    longest on average (the most informative one to look at)."""
    fig = new_figure(12.0, 6.6)
    agent = int(np.argmax([a["mean_steps"] for a in summary["per_agent"]]))
    first = summary["per_agent"][agent]
    steps = greedy["steps"][agent]
    runs = [p[:n] for p, n in zip(greedy["positions"][agent], steps)]
    hits = np.concatenate(
        [
            p[:n][c[:n]]
            for p, c, n in zip(greedy["positions"][agent], greedy["collided"][agent], steps)
        ]
    )
    title = (
        f"greedy policy of run {agent} (longest drives): {first['not_ended_by_error']}/"
        f"{summary['starts']} never above the error limit, {first['arrivals']} arrive, "
        f"{first['runs_with_collisions']} collide, first corner missed "
        f"{first['first_corner_missed']}x{went_straight(first)}"
    )
    draw_map(
        fig.add_subplot(),
        greedy["walls"],
        {"training": greedy["route_training"]},
        {"training": runs},
        collisions={"training": hits.reshape(-1, 2)},
        title=title,
    )
    return fig


def sonar_rl_figures(arrays: dict, folder: Path) -> dict[str, Figure]:
    figures = {"q_learning.png": rl_training_figure(arrays)}
    folder = Path(folder)
    if (folder / "greedy.npz").is_file():
        with np.load(folder / "greedy.npz") as f:
            greedy = {k: f[k] for k in f.files}
        summary = json.loads((folder / "greedy.json").read_text())
        figures["greedy.png"] = greedy_figure(greedy, summary)
    return figures
