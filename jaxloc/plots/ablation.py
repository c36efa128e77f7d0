"""Figures of `python -m jaxloc.ablation` from its variants' `metrics.npz` (matplotlib on
the Agg canvas, no JAX): `plot_ablation(out, folders)` writes `out/figures/*.png`."""

from __future__ import annotations

from pathlib import Path

from jaxloc import results
from jaxloc.plots.common import draw_band, new_figure, save_figures

PANELS = (
    ("control_completion", "completion", (0.0, 1.0)),
    ("control_distance", "distance along the path (cells)", None),
    ("test", "offline error, test logs", None),
)


def plot_ablation(out: Path, folders: dict[str, Path]) -> list[Path]:
    """One figure per configuration: each variant's completion, distance and test error
    against training passes (mean over seeds, ± std band)."""
    arrays = {name: results.load_metrics(folder) for name, folder in folders.items()}
    if not arrays:
        return []
    confs = results.configurations_of(next(iter(arrays.values())))
    figures = {}
    for cid, labels in enumerate(confs):
        fig = new_figure(12, 3.6)
        axes = fig.subplots(1, len(PANELS))
        for ax, (metric, title, limits) in zip(axes, PANELS):
            for name, a in arrays.items():
                names = [str(n) for n in a["metric_names"]]
                runs = a["metrics"][a["config_id"] == cid][:, :, names.index(metric)]
                draw_band(ax, a["passes"], runs, limits=limits, label=name)
            ax.set_title(title)
            ax.set_xlabel("training passes")
        axes[0].legend(fontsize=7)
        fig.suptitle(", ".join(f"{k} {v}" for k, v in labels.items()))
        slug = "_".join(f"{k}{v}" for k, v in labels.items())
        figures[f"variants_{slug}.png"] = fig
    (out / "figures").mkdir(parents=True, exist_ok=True)
    return save_figures(figures, out / "figures")
