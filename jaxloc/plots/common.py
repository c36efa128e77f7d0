"""What the figures of every sweep share: loading a metric's runs, mean ± std over seeds,
a figure on the Agg canvas, curves with bands, colours, captions and writing PNGs.

Aggregation over seeds: experiments with any non-finite metric are left out (as in
`summary.json`); curves are the mean over the remaining seeds, bands mean ± one std.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxloc.runtime import results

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


def legend_below(fig: Figure, handles: list) -> None:
    """The figure's legend in one row under its panels."""
    fig.legend(
        handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9, frameon=False
    )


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


# --- writing ------------------------------------------------------------------------------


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
