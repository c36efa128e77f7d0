"""Figures from a finished sweep's `metrics.npz`: `python -m jaxloc.plots NAME FOLDER`.

`plot_sweep(name, folder)` writes PNGs into `folder/figures/` and returns their paths. Each
sweep has one entry in `PLOTTERS`, a function from the loaded arrays (and the folder, for
what else the run recorded) to named figures, so a new sweep only needs a new entry.
Figures are built as plain `matplotlib.figure.Figure`s on the Agg canvas (no pyplot, no
global state, no JAX), so this also runs on headless machines.

Aggregation over seeds: experiments with any non-finite metric are left out (as in
`summary.json`); curves are the mean over the remaining seeds, bands mean ± one std.
"""

from __future__ import annotations

import io
import json
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from jaxloc import results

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
BAND_ALPHA = 0.2
DPI = 120


# --- aggregation --------------------------------------------------------------------------


def metric_index(arrays: dict, name: str) -> int:
    names = [str(n) for n in arrays["metric_names"]]
    if name not in names:
        raise KeyError(f"metric {name!r} not in metrics.npz (has: {', '.join(names)})")
    return names.index(name)


def seed_runs(arrays: dict, config_id: int, metric: str) -> np.ndarray:
    """[n_seeds, n_evals] values of one metric for one configuration, finite runs only."""
    m = arrays["metrics"]
    rows = (arrays["config_id"] == config_id) & np.isfinite(m).all(axis=(1, 2))
    return m[rows, :, metric_index(arrays, metric)].astype(np.float64)


def mean_std(runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over seeds (axis 0); std is 0 for a single seed."""
    return runs.mean(axis=0), runs.std(axis=0)


def seed_note(arrays: dict) -> str:
    """'3 seeds' or '2-3 seeds' (finite runs per configuration), for captions.

    Configurations without any finite run are left out: their panels say so themselves.
    """
    finite = np.isfinite(arrays["metrics"]).all(axis=(1, 2))
    counts = np.bincount(arrays["config_id"][finite], minlength=len(configs(arrays)))
    counts = counts[counts > 0] if counts.any() else np.zeros(1, int)
    lo, hi = int(counts.min()), int(counts.max())
    return plural(hi, "seed") if lo == hi else f"{lo}-{hi} seeds"


def configs(arrays: dict) -> list[dict]:
    return results.configurations_of(arrays)


def unique(values) -> list:
    return sorted(set(values))


# --- drawing helpers ----------------------------------------------------------------------


def new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)  # explicit Agg canvas: rendering never depends on the user's backend
    return fig


def draw_band(
    ax,
    passes: np.ndarray,
    runs: np.ndarray,
    band: bool = True,
    limits: tuple[float, float] | None = None,
    **line,
) -> None:
    """Mean curve over seeds, with a mean ± std band; markers when there are few points.

    `limits` clips the band to the metric's possible range (a fraction cannot pass 1).
    """
    if len(runs) == 0:
        return
    mean, std = mean_std(runs)
    if len(passes) < 3:
        line.setdefault("marker", "o")
    (curve,) = ax.plot(passes, mean, **line)
    if band and len(runs) > 1:
        lo, hi = mean - std, mean + std
        if limits is not None:
            lo, hi = np.clip(lo, *limits), np.clip(hi, *limits)
        ax.fill_between(passes, lo, hi, color=curve.get_color(), alpha=BAND_ALPHA, linewidth=0)


def no_data(ax, text: str = "no finite runs") -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.5")


def plural(n: int, word: str) -> str:
    return f"{n} {word}{'s' * (n != 1)}"


def hidden_colours(hiddens: list) -> dict:
    """Ordered colours for hidden sizes: dark (small) to light (large), all visible on white."""
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    steps = np.linspace(0.0, 0.8, len(hiddens)) if len(hiddens) > 1 else [0.0]
    return {h: cmap(s) for h, s in zip(hiddens, steps, strict=True)}


def horizon_colours(horizons: list) -> dict:
    """Dark for the shortest horizon, lighter for longer ones (as in the thesis)."""
    from matplotlib import colormaps

    cmap = colormaps["Blues"]
    steps = np.linspace(0.95, 0.5, len(horizons)) if len(horizons) > 1 else [0.95]
    return {h: cmap(s) for h, s in zip(horizons, steps, strict=True)}


# --- grid world ---------------------------------------------------------------------------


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
    fig.legend(
        handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9, frameon=False
    )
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


# --- alternating sequence -----------------------------------------------------------------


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


# --- grid-world Q-learning ---------------------------------------------------------------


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
    fig.legend(
        handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9, frameon=False
    )
    fig.suptitle(
        "Grid world: Q-learning from prediction error, per epoch "
        f"(mean ± std over {seed_note(arrays)})",
        fontsize=11,
    )
    return fig


def grid_world_rl_figures(arrays: dict, folder: Path) -> dict[str, Figure]:
    return {"q_learning.png": rl_figure(arrays, folder)}


PLOTTERS: dict[str, Callable[[dict, Path], dict[str, Figure]]] = {
    "grid_world": lambda arrays, folder: grid_world_figures(arrays),
    "alternating": lambda arrays, folder: alternating_figures(arrays),
    "grid_world_rl": grid_world_rl_figures,
    "sonar": lambda arrays, folder: _sonar("sonar_figures")(arrays, folder),
    "sonar_rl": lambda arrays, folder: _sonar("sonar_rl_figures")(arrays, folder),
}


def _sonar(name: str):
    from jaxloc import sonar_figures  # it builds on this module's helpers

    return getattr(sonar_figures, name)


# --- entry points -------------------------------------------------------------------------


def plotter(name: str) -> Callable[[dict, Path], dict[str, Figure]]:
    if name not in PLOTTERS:
        raise ValueError(f"no figures for sweep {name!r} (known: {', '.join(PLOTTERS)})")
    return PLOTTERS[name]


def save_figures(figures: dict[str, Figure], folder: Path) -> list[Path]:
    """Write each figure as `folder/NAME` (atomically: never a half-written PNG)."""
    written = []
    for filename, fig in figures.items():
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png")
        path = Path(folder) / filename
        results.atomic_write_bytes(path, buffer.getvalue())
        written.append(path)
    return written


def plot_sweep(name: str, folder) -> list[Path]:
    """Write the figures of sweep `name` from `folder/metrics.npz` into `folder/figures/`."""
    make = plotter(name)  # an unknown name fails before anything is read
    folder = Path(folder)
    return save_figures(make(results.load_metrics(folder), folder), folder / "figures")


def swept_by(folder: Path) -> str | None:
    """The sweep whose run is in `folder`, from its `provenance.json`: its `sweep`, or for
    older records the sweep named in its command (None if unknown)."""
    record = results.read_provenance(folder)
    if "sweep" in record:
        sweep = record["sweep"]
        return sweep if isinstance(sweep, str) and sweep in PLOTTERS else None
    try:
        words = shlex.split(record["command"])
        names = [w for w in words[words.index("jaxloc.sweep") + 1 :] if w in PLOTTERS]
    except (ValueError, KeyError, TypeError, AttributeError):
        return None
    return names[0] if len(names) == 1 else None


def main(argv=None) -> int:
    from jaxloc.cli import Parser, UsageError

    parser = Parser(
        prog="python -m jaxloc.plots", description="Regenerate the figures of a finished sweep."
    )
    parser.add_argument("name", help=f"sweep: {', '.join(PLOTTERS)}")
    parser.add_argument("folder", type=Path, help="results folder holding metrics.npz")
    try:
        args = parser.parse_args(argv)
        plotter(args.name)
        if not (args.folder / "metrics.npz").is_file():
            raise UsageError(f"{args.folder} holds no metrics.npz")
        ran = swept_by(args.folder)
        if ran not in (None, args.name):
            raise UsageError(
                f"{args.folder} holds a run of the {ran} sweep, not {args.name}: "
                f"python -m jaxloc.plots {ran} {args.folder}"
            )
    except (UsageError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for path in plot_sweep(args.name, args.folder):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
