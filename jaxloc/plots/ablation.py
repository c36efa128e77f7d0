"""Figures of `python -m jaxloc.ablation` from its variants' `metrics.npz` (matplotlib on
the Agg canvas, no JAX): `plot_ablation(out, folders, metrics)` writes `out/figures/*.png`."""

from __future__ import annotations

from pathlib import Path

from jaxloc.plots.common import draw_band, new_figure, save_figures
from jaxloc.runtime import results

TITLES = {
    "control_completion": "predictive control: completion",
    "control_distance": "predictive control: distance (cells)",
    "completion": "completion",
    "distance": "distance along the path",  # grid cells, or the sonar route's marks
    "first_corner": "first corner made (of the starts)",
    "arrived": "episodes that arrive",
    "ended_by_error": "episodes ended by the error limit",
    "steps": "steps per episode",
    "collisions": "steps against a wall per episode",
    "test": "offline error, test logs",
    "train": "offline error, training logs",
}
FRACTIONS = {"completion", "control_completion", "first_corner", "arrived", "ended_by_error"}
COUNTS = {"distance", "control_distance", "steps", "collisions", "moved", "test", "train"}
BANDS_UP_TO = 3  # variants: more std bands than this hide the curves


def plot_ablation(out: Path, folders: dict[str, Path], metrics) -> list[Path]:
    """One figure per configuration: each variant's curve of each of `metrics` (at most
    the first three) against what the runs count (mean over seeds, ± std band)."""
    arrays = {name: results.load_metrics(folder) for name, folder in folders.items()}
    if not arrays:
        return []
    first = next(iter(arrays.values()))
    confs = results.configurations_of(first)
    panels = list(metrics)[:3]
    unit = {"pass": "passes"}.get(str(first["unit"]), f"{first['unit']}s")
    figures = {}
    for cid, labels in enumerate(confs):
        fig = new_figure(4 * len(panels), 3.6)
        axes = fig.subplots(1, len(panels), squeeze=False)[0]
        for ax, metric in zip(axes, panels):
            limits = (0, 1) if metric in FRACTIONS else (0, None) if metric in COUNTS else None
            for name, a in arrays.items():
                names = [str(n) for n in a["metric_names"]]
                runs = a["metrics"][a["config_id"] == cid][:, :, names.index(metric)]
                band = len(arrays) <= BANDS_UP_TO
                draw_band(ax, a["passes"], runs, band=band, limits=limits, label=name)
            ax.set_title(TITLES.get(metric, metric))
            ax.set_xlabel(f"training {unit}")
        axes[0].legend(fontsize=7)
        fig.suptitle(", ".join(f"{k} {v}" for k, v in labels.items()))
        slug = "_".join(f"{k}{v}" for k, v in labels.items())
        figures[f"variants_{slug}.png"] = fig
    (out / "figures").mkdir(parents=True, exist_ok=True)
    return save_figures(figures, out / "figures")
