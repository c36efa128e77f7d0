"""Figures of the `grid_world_recognition` sweep, from its `metrics.npz` and the
`recognition.npz` its `finish` writes: training curves, recognition accuracy against the
steps of a drive, the confusion at the end, the lead lag, and the bank's errors along one
drive of each path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from jaxloc.plots.common import configs, draw_band, new_figure, no_data, seed_note, seed_runs

BANK, BASELINE = "C0", "C3"
SLUGS = {"hidden": "h", "train_logs": "logs"}  # configuration labels of a bank
WORDS = {"hidden": "hidden", "train_logs": "training logs"}
SHOWN_RUNNING = 0.1  # the accuracy curve ends where fewer of the drives than this still run


def load(folder: Path) -> dict[str, np.ndarray]:
    with np.load(Path(folder) / "recognition.npz") as f:
        return {k: f[k] for k in f.files}


def recognition_figures(arrays: dict, folder: Path) -> dict[str, Figure]:
    found = load(folder)
    figures = {"training.png": training_figure(arrays)}
    for c, labels in enumerate(bank_configurations(found)):
        slug = "_".join(f"{SLUGS[k]}{v}" for k, v in labels.items())
        title = (
            ", ".join(f"{v} {WORDS[k]}" for k, v in labels.items())
            + f", window {int(found['window'])} (baseline {int(found['baseline_window'])})"
        )
        figures[f"accuracy_{slug}.png"] = accuracy_figure(found, c, title)
        figures[f"confusion_{slug}.png"] = confusion_figure(found, c, title)
        figures[f"lag_{slug}.png"] = lag_figure(found, c, title)
        figures[f"errors_{slug}.png"] = errors_figure(found, c, title)
    return figures


def bank_configurations(found: dict) -> list[dict]:
    """The labels of each configuration of banks in `recognition.npz` (hidden, logs)."""
    labels = [k for k in SLUGS if f"config_{k}" in found]
    n = len(found[f"config_{labels[0]}"])
    return [{k: found[f"config_{k}"][i].item() for k in labels} for i in range(n)]


def training_figure(arrays: dict) -> Figure:
    """Per path: the online error on its own drives and on the other paths' drives."""
    confs = configs(arrays)
    fig = new_figure(4.5 * 2, 3.6)
    axes = fig.subplots(1, 2)
    for ax, metric, title in zip(
        axes,
        ("online_own", "online_others"),
        ("online error, own path's drives", "online error, other paths' drives"),
    ):
        for cid, c in enumerate(confs):
            label = c.get("path", c.get("route"))  # grid paths, sonar routes
            draw_band(ax, arrays["passes"], seed_runs(arrays, cid, metric), label=label)
        ax.set_title(title)
        ax.set_xlabel("training passes")
        ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"mean per step, ± std over {seed_note(arrays)}")
    return fig


def accuracy_figure(found: dict, c: int, title: str) -> Figure:
    """Fraction of the running drives recognised at each step, bank against baseline, with
    the steps at which each path's drives first leave the prefix it shares."""
    fig = new_figure(6.5, 3.8)
    ax = fig.subplots()
    running = found["running_by_step"]
    shown = running >= SHOWN_RUNNING * running.max()  # few drives left: noise
    steps = np.arange(len(running))[shown]
    ax.plot(steps, found["accuracy_by_step"][c][shown], color=BANK, label="bank of networks")
    integrated = "afresh_accuracy_by_step" in found  # runs before it: the baseline afresh
    ax.plot(
        steps,
        found["baseline_accuracy_by_step"][c][shown],
        color=BASELINE,
        linestyle="--",
        label="nearest window, integrated as the bank" if integrated else "nearest window",
    )
    if integrated:
        ax.plot(
            steps,
            found["afresh_accuracy_by_step"][c][shown],
            color=BASELINE,
            linestyle=":",
            label="nearest window afresh",
        )
    for cells in np.unique(found["parting_step"]):
        ax.axvline(cells, color="0.85", linewidth=0.5, zorder=0)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("step of the drive")
    ax.set_ylabel("recognised (of the drives still running)")
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(
        title + f"\n(grey: steps at which drives leave a shared prefix; to where "
        f"{SHOWN_RUNNING:.0%} of the drives still run)",
        fontsize=9,
    )
    return fig


def end_confusion(winner, drive_len, n_paths: int) -> np.ndarray:
    ends = np.take_along_axis(winner, (drive_len - 1)[..., None].astype(int), axis=-1)[..., 0]
    return np.stack([np.bincount(ends[:, p].ravel(), minlength=n_paths) for p in range(n_paths)])


def confusion_figure(found: dict, c: int, title: str) -> Figure:
    paths = [str(p) for p in found["paths"]]
    fig = new_figure(9.5, 4.2)
    axes = fig.subplots(1, 2)
    for ax, name, label in zip(
        axes, ("winner", "baseline_winner"), ("bank of networks", "nearest window")
    ):
        counts = end_confusion(found[name][c], found["drive_len"], len(paths))
        ax.imshow(counts, cmap="Blues", vmin=0, vmax=counts.sum(axis=1).max())
        for i, j in np.ndindex(counts.shape):
            colour = "white" if counts[i, j] > 0.6 * counts[i].sum() else "black"
            ax.text(j, i, str(counts[i, j]), ha="center", va="center", fontsize=7, color=colour)
        ax.set_xticks(range(len(paths)), paths, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(len(paths)), paths, fontsize=7)
        ax.set_xlabel("recognised at the end of the drive")
        ax.set_ylabel("path driven")
        ax.set_title(label)
    fig.suptitle(title)
    return fig


def lag_figure(found: dict, c: int, title: str) -> Figure:
    """Per path, the step from which the right path keeps winning, relative to the step at
    which the drive leaves the prefix it shares; drives never recognised to the end are
    counted above the plot."""
    paths = [str(p) for p in found["paths"]]
    fig = new_figure(7.5, 3.8)
    ax = fig.subplots()
    for offset, name, colour, label in (
        (-0.15, "lead_step", BANK, "bank of networks"),
        (0.15, "baseline_lead_step", BASELINE, "nearest window"),
    ):
        lead, length = found[name][c], found["drive_len"]
        lag = (lead - found["parting_step"]).astype(float)
        for p in range(len(paths)):
            kept = lead[:, p] < length[:, p]
            values = lag[:, p][kept]
            jitter = (
                np.linspace(-0.08, 0.08, len(values)) if len(values) > 1 else np.zeros(len(values))
            )
            ax.scatter(
                p + offset + jitter,
                values,
                s=6,
                color=colour,
                alpha=0.5,
                label=label if p == 0 else None,
            )
            never = int((~kept).sum())
            if never:
                ax.annotate(
                    f"{never} never",
                    (p + offset, 1.0),
                    xycoords=("data", "axes fraction"),
                    ha="center",
                    va="bottom",
                    fontsize=6,
                    color=colour,
                )
    ax.axhline(0, color="0.6", linewidth=0.8)
    ax.set_xticks(range(len(paths)), paths, fontsize=8)
    ax.set_ylabel("lead step − parting step")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9, pad=14)
    return fig


def errors_figure(found: dict, c: int, title: str) -> Figure:
    """The bank's windowed online errors along the first drive of each path (seed 0)."""
    paths = [str(p) for p in found["paths"]]
    trace = found["trace"][c]  # [paths driven, networks, T]
    cols = 3
    rows = -(-len(paths) // cols)
    fig = new_figure(4 * cols, 2.8 * rows)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for p, ax in enumerate(axes):
        if p >= len(paths):
            ax.set_visible(False)
            continue
        n = int(found["drive_len"][0, p, 0])
        if n < 2:
            no_data(ax, "empty drive")
            continue
        for k, name in enumerate(paths):
            ax.plot(
                np.arange(1, n),
                trace[p, k, 1:n],
                linewidth=2.0 if k == p else 0.8,
                color=f"C{k}",
                label=name,
            )
        ax.axvline(found["parting_step"][0, p, 0], color="0.5", linestyle=":", linewidth=0.8)
        ax.set_yscale("log")
        ax.set_title(f"drive along {paths[p]}", fontsize=9)
        ax.set_xlabel("step")
    axes[0].legend(fontsize=6, title="network of", title_fontsize=6)
    fig.suptitle(f"{title}: windowed online error of each network (seed 0; dotted: parting)")
    return fig
