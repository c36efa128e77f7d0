"""Figure of the simulated hospital (protocol §4): walls, routes and driven trajectories.

NumPy arrays in, PNG out; a plain `matplotlib.figure.Figure` on the Agg canvas (no pyplot,
no JAX), like the rest of `jaxloc.plots`, so it runs on headless machines without the
simulator.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

ROUTE_COLOURS = {"training": "tab:blue", "overlapping": "tab:orange", "different": "tab:red"}
_FALLBACK = ("tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def _runs(value) -> list[np.ndarray]:
    """One trajectory `[T, >=2]` or several (`[N, T, >=2]` or a sequence) as a list."""
    if isinstance(value, np.ndarray) and value.ndim == 2:
        return [value]
    return [np.asarray(v) for v in value]


def draw_map(
    ax,
    walls: np.ndarray,
    routes: Mapping[str, np.ndarray],
    trajectories: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    *,
    collisions: Mapping[str, np.ndarray] | None = None,
    title: str = "",
    legend: bool = True,
) -> list[Line2D]:
    """Draw walls, routes, trajectories and collision places on `ax`; returns the legend
    handles (also drawn below the axes when `legend`)."""
    walls = np.asarray(walls, dtype=np.float64)
    ax.add_collection(LineCollection(walls.reshape(-1, 2, 2), colors="0.15", linewidths=1.6))
    names = list(dict.fromkeys([*routes, *trajectories]))
    colours = {n: ROUTE_COLOURS.get(n, _FALLBACK[i % len(_FALLBACK)]) for i, n in enumerate(names)}
    handles = [Line2D([], [], color="0.15", lw=1.6, label="walls")]
    # Earlier names are drawn wider and underneath, so shared stretches show both colours.
    # Trajectories: translucent, earlier names wider and underneath, so shared stretches
    # show both colours. Routes: thin dashed polylines on top.
    widths = {n: 1.2 + 0.9 * (len(names) - 1 - i) for i, n in enumerate(names)}
    for name in names:
        for run in _runs(trajectories.get(name, [])):
            ax.plot(
                run[:, 0],
                run[:, 1],
                color=colours[name],
                lw=widths[name],
                alpha=0.45,
                solid_capstyle="round",
            )
    for name in names:
        colour = colours[name]
        if name in routes:
            r = np.asarray(routes[name])
            ax.plot(r[:, 0], r[:, 1], ls="--", color=colour, lw=0.9, marker="o", ms=3)
            ax.plot(r[-1, 0], r[-1, 1], marker="s", ms=7, color=colour)
        handles.append(
            Line2D(
                [],
                [],
                color=colour,
                ls="--",
                marker="o",
                ms=3,
                lw=0.9,
                label=f"{name} route (square: end)",
            )
        )
    n_traj = sum(len(_runs(v)) for v in trajectories.values())
    if n_traj:
        handles.append(
            Line2D([], [], color="0.4", lw=2.0, alpha=0.45, label=f"driven trajectories ({n_traj})")
        )
    for name, places in (collisions or {}).items():
        places = np.asarray(places).reshape(-1, 2)
        if len(places):
            ax.plot(
                places[:, 0],
                places[:, 1],
                ls="none",
                marker="x",
                ms=6,
                color=colours.get(name, "black"),
            )
    if collisions:
        handles.append(Line2D([], [], ls="none", marker="x", color="black", label="collisions"))
    starts = {tuple(np.asarray(r)[0]) for r in routes.values()}
    for x, y in starts:
        ax.plot(x, y, marker="o", ms=10, mfc="none", mec="black", mew=1.5)
    if starts:
        handles.append(
            Line2D([], [], ls="none", marker="o", ms=10, mfc="none", mec="black", label="start")
        )
    lo, hi = walls.reshape(-1, 2).min(0), walls.reshape(-1, 2).max(0)
    pad = 0.5
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.grid(True, lw=0.3, alpha=0.5)
    if legend:
        ax.legend(
            handles=handles,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.09),
            ncol=3,
            fontsize=9,
            frameon=False,
        )
    return handles


def plot_hospital_map(
    walls: np.ndarray,
    routes: Mapping[str, np.ndarray],
    trajectories: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    path: str | Path,
    *,
    collisions: Mapping[str, np.ndarray] | None = None,
    title: str = "Simulated hospital: routes and teacher trajectories",
    dpi: int = 150,
) -> Path:
    """Write the map as a PNG at `path` and return it.

    `walls` `[S, 4]` (x0, y0, x1, y1) m; `routes` name -> waypoints `[K, 2]` (dashed, with
    markers; the start is a circle); `trajectories` name -> `[T, >=2]` poses or several
    such runs (thin solid lines, same colour as the route of that name); `collisions`
    name -> `[N, 2]` places (crosses).
    """
    fig = Figure(figsize=(12, 6.2))
    FigureCanvasAgg(fig)
    draw_map(fig.add_subplot(), walls, routes, trajectories, collisions=collisions, title=title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")  # keeps the legend below the axes
    return path
