"""Figures of the bootstrapping sweep (`grid_world_bootstrap`): completion and training-set
size of every arm against passes, and the drives the bootstrap arm added, on the path,
round by round."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from jaxloc.plots.common import configs, draw_band, new_figure, no_data, seed_note, seed_runs

ARMS = ("bootstrap", "passes_only", "teacher_logs", "teacher_start")
ARM_LABELS = {
    "bootstrap": "bootstrap (own completed drives added)",
    "passes_only": "same passes, nothing added",
    "teacher_logs": "as many teacher logs added",
    "teacher_start": "teacher logs from the start",
}
ARM_COLOURS = {
    "bootstrap": "tab:red",
    "passes_only": "0.4",
    "teacher_logs": "tab:blue",
    "teacher_start": "black",
}
ARM_STYLES = {"bootstrap": "-", "passes_only": "--", "teacher_logs": "-", "teacher_start": ":"}


def rounds_figure(arrays: dict) -> Figure:
    """Columns: configurations; rows: predictive-control completion, training-set size."""
    confs = configs(arrays)
    passes = arrays["passes"]
    fig = new_figure(max(6.4, 4.2 * len(confs) + 0.5), 6.0)
    axes = fig.subplots(2, len(confs), sharex=True, squeeze=False)
    for c, conf in enumerate(confs):
        top, bottom = axes[0, c], axes[1, c]
        top.set_title(f"horizon {conf['horizon']}, {conf['hidden']} hidden", fontsize=9)
        if len(seed_runs(arrays, c, "added")) == 0:
            no_data(top)
            continue
        for arm in ARMS:
            line = dict(color=ARM_COLOURS[arm], linestyle=ARM_STYLES[arm], linewidth=1.3)
            runs = seed_runs(arrays, c, f"completion_{arm}")
            draw_band(top, passes, runs, limits=(0.0, 1.0), label=ARM_LABELS[arm], **line)
            draw_band(bottom, passes, seed_runs(arrays, c, f"logs_{arm}"), band=False, **line)
        top.set_ylim(0, 1)
        top.grid(alpha=0.3)
        bottom.grid(alpha=0.3)
        bottom.set_xlabel("training passes", fontsize=9)
        if c == 0:
            top.set_ylabel("predictive-control completion", fontsize=9)
            bottom.set_ylabel("logs in the training set", fontsize=9)
    axes[0, 0].legend(fontsize=8, loc="upper left")
    fig.suptitle(f"Bootstrapping (mean ± std over {seed_note(arrays)})", fontsize=10)
    return fig


def added_drives_figure(drives, conf: dict, group: str, seed: int = 0, panels: int = 6) -> Figure:
    """The drives the bootstrap arm of one seed added to its training set, on the grid
    over the taught path, in `panels` panels of consecutive rounds."""
    path = drives["original_path"]
    cells, length, added_in = (drives[f"{group}_{k}"][seed] for k in ("cells", "len", "round"))
    own = np.flatnonzero(added_in >= 0)
    rounds = np.unique(added_in[own])
    bins = np.array_split(rounds, min(panels, max(len(rounds), 1)))
    columns = min(3, len(bins))
    rows = -(-len(bins) // columns)
    fig = new_figure(3.0 * columns + 0.3, 3.0 * rows + 0.6)
    axes = fig.subplots(rows, columns, squeeze=False)
    rng = np.random.default_rng(0)  # a small fixed jitter keeps overlapping drives apart
    for ax, rounds_here in zip(axes.flat, bins):
        ax.plot(path[:, 1], path[:, 0], color="0.8", linewidth=5, solid_capstyle="round")
        here = [i for i in own if added_in[i] in rounds_here]
        for i in here:
            walked = cells[i, : length[i]].astype(float) + rng.uniform(-0.2, 0.2, 2)
            ax.plot(walked[:, 1], walked[:, 0], color="tab:red", linewidth=0.6, alpha=0.5)
        if len(rounds_here) == 0:
            no_data(ax, "no drive was added")
            title = "no drive added"
        else:
            first, last = int(rounds_here[0]) + 1, int(rounds_here[-1]) + 1
            span = f"round {first}" if first == last else f"rounds {first}-{last}"
            title = f"{span}: {len(here)} drive{'s' * (len(here) != 1)}"
        ax.set_title(title, fontsize=9)
        ax.set_xlim(-0.5, path.max() + 1.5)
        ax.set_ylim(path.max() + 1.5, -0.5)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(bins) :]:
        ax.set_visible(False)
    fig.suptitle(
        f"Drives kept by the bootstrap arm (seed {seed}, horizon {conf['horizon']}, "
        f"{conf['hidden']} hidden; grey: the taught path)",
        fontsize=10,
    )
    return fig


def bootstrap_figures(arrays: dict, folder: Path) -> dict[str, Figure]:
    figures = {"rounds.png": rounds_figure(arrays)}
    drives_file = Path(folder) / "added_drives.npz"
    if drives_file.is_file():
        with np.load(drives_file) as drives:
            for conf in configs(arrays):
                group = f"n{conf['horizon']}_h{conf['hidden']}"
                figures[f"added_drives_{group}.png"] = added_drives_figure(drives, conf, group)
    return figures
