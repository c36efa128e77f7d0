"""Figures from a finished sweep's `metrics.npz`: `python -m jaxloc.plots NAME FOLDER`.

`plot_sweep(name, folder)` writes PNGs into `folder/figures/` and returns their paths. Each
sweep has one entry in `PLOTTERS`, a function from the loaded arrays (and the folder, for
what else the run recorded) to named figures, so a new sweep only needs a new entry.
Figures are built as plain `matplotlib.figure.Figure`s on the Agg canvas (no pyplot, no
global state, no JAX), so this also runs on headless machines.

One module per sweep, on the helpers of `common` (aggregation over seeds, drawing, saving):

* `grid_world`, `alternating`, `grid_world_rl`, `learners` (`grid_world_ppo`,
  `grid_world_dqn`, `grid_world_imitation`, `grid_world_anchored`, `sonar_ppo`,
  `sonar_dqn`), `recognition` (`grid_world_recognition`, `sonar_recognition`), `bootstrap`
  (`grid_world_bootstrap`): the figures of those sweeps;
* `sonar`: the sonar and sonar_rl sweeps, on the floor plan drawn by `hospital`;
* `localization`: `python -m jaxloc.localization`; `ablation`: `python -m jaxloc.ablation`.

The names below that come from `common`, `grid_world`, `alternating` and `grid_world_rl`
are also importable from `jaxloc.plots`, as they were from the single module it replaced.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable
from pathlib import Path

from matplotlib.figure import Figure

from jaxloc.plots.alternating import alternating_figure, alternating_figures
from jaxloc.plots.bootstrap import bootstrap_figures
from jaxloc.plots.common import (
    BAND_ALPHA,
    DPI,
    configs,
    draw_band,
    hidden_colours,
    horizon_colours,
    mean_std,
    metric_index,
    new_figure,
    no_data,
    plural,
    save_figures,
    seed_note,
    seed_runs,
    unique,
)
from jaxloc.plots.grid_world import (
    ERROR_COLOURS,
    ERROR_DRAW_ORDER,
    ERROR_SETS,
    ERROR_STYLES,
    LOG_STYLES,
    control_figure,
    final_errors_figure,
    grid_world_figures,
    training_curves_figure,
)
from jaxloc.plots.grid_world_rl import grid_world_rl_figures, rl_figure, source_control
from jaxloc.plots.learners import learner_figures
from jaxloc.plots.recognition import recognition_figures
from jaxloc.plots.sonar import sonar_figures, sonar_rl_figures
from jaxloc.runtime import results

__all__ = [
    "BAND_ALPHA",
    "DPI",
    "ERROR_COLOURS",
    "ERROR_DRAW_ORDER",
    "ERROR_SETS",
    "ERROR_STYLES",
    "LOG_STYLES",
    "PLOTTERS",
    "alternating_figure",
    "alternating_figures",
    "configs",
    "control_figure",
    "draw_band",
    "final_errors_figure",
    "grid_world_figures",
    "grid_world_rl_figures",
    "hidden_colours",
    "horizon_colours",
    "main",
    "mean_std",
    "metric_index",
    "new_figure",
    "no_data",
    "plot_sweep",
    "plotter",
    "plural",
    "rl_figure",
    "save_figures",
    "seed_note",
    "seed_runs",
    "source_control",
    "swept_by",
    "training_curves_figure",
    "unique",
]

PLOTTERS: dict[str, Callable[[dict, Path], dict[str, Figure]]] = {
    "grid_world": lambda arrays, folder: grid_world_figures(arrays),
    "alternating": lambda arrays, folder: alternating_figures(arrays),
    "grid_world_rl": grid_world_rl_figures,
    "grid_world_ppo": learner_figures("grid_world_ppo"),
    "grid_world_dqn": learner_figures("grid_world_dqn"),
    "grid_world_imitation": learner_figures("grid_world_imitation"),
    "grid_world_anchored": learner_figures("grid_world_anchored"),
    "grid_world_recognition": recognition_figures,
    "grid_world_bootstrap": bootstrap_figures,
    "sonar_recognition": recognition_figures,
    "sonar": sonar_figures,
    "sonar_rl": sonar_rl_figures,
    "sonar_ppo": learner_figures("sonar_ppo"),
    "sonar_dqn": learner_figures("sonar_dqn"),
}


def plotter(name: str) -> Callable[[dict, Path], dict[str, Figure]]:
    if name not in PLOTTERS:
        raise ValueError(f"no figures for sweep {name!r} (known: {', '.join(PLOTTERS)})")
    return PLOTTERS[name]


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
    """`python -m jaxloc.plots NAME FOLDER` (see `__main__`): 0, or 2 on a usage error."""
    from jaxloc.runtime.cli import Parser, UsageError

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
