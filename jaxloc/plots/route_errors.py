"""Figure of `python -m jaxloc.route_errors` from its `steps.npz` and `errors.json`
(matplotlib on the Agg canvas, no JAX): `plot_route_errors(folder)` writes
`folder/figures/route_errors.png` and returns its path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.patches import Patch

from jaxloc.plots.common import new_figure, save_figures

COLOURS = {"sensor_miss": "tab:green", "motor_miss": "tab:orange", "revisions": "tab:blue"}
LABELS = {
    "sensor_miss": "newest prediction: sensor miss",
    "motor_miss": "newest prediction: motor miss",
    "revisions": "older predictions revised",
}


def route_errors_figure(steps: dict, errors: dict):
    """One panel per drive: the online error per step in its three parts (mean over the
    networks), stacked, and the step where the drive leaves the training drive."""
    routes = list(errors["lengths"])
    parts = list(errors["parts"])
    fig = new_figure(11.0, 7.5)
    axes = fig.subplots(len(routes), 1, sharex=True, sharey=True)
    for ax, route in zip(axes, routes, strict=True):
        n = int(steps[f"length_{route}"])
        mean = steps[f"terms_{route}"][:, :n].mean(axis=0)  # [n, 3]
        ax.stackplot(
            np.arange(n), mean.T, colors=[COLOURS[p] for p in parts], linewidth=0, alpha=0.85
        )
        parting = int(steps[f"parting_{route}"])
        if parting < n:
            ax.axvline(parting, color="0.3", linestyle=":", linewidth=1)
        total = errors["mean"][route]["all"]["total"]
        ax.set_title(f"{route} drive: total {total:.2f}", fontsize=10)
        ax.set_ylabel("online error")
    axes[-1].set_xlabel("step (dotted: where the drive leaves the training drive)")
    handles = [Patch(color=COLOURS[p], label=LABELS[p]) for p in parts]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    return fig


def plot_route_errors(folder: Path) -> list[Path]:
    folder = Path(folder)
    errors = json.loads((folder / "errors.json").read_text())
    with np.load(folder / "steps.npz") as f:
        steps = {k: f[k] for k in f.files}
    return save_figures(
        {"route_errors.png": route_errors_figure(steps, errors)}, folder / "figures"
    )
