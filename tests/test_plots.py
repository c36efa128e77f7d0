"""Figures from small synthetic results folders (no sweep run, no /tmp dependency)."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.colors import to_rgb

from jaxloc import plots
from jaxloc.runtime import results

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GRID_NAMES = (
    "train",
    "test",
    "overlapping",
    "different",
    "control_distance",
    "control_completion",
    "train_loss",
)
ALT_NAMES = ("error", "accuracy_1step", "train_loss")


def fake_arrays(configurations, names, seeds=3, n_evals=6, rng_seed=0) -> dict:
    """Decaying errors, rising control metrics, in the layout `jaxloc.sweep` writes."""
    rng = np.random.default_rng(rng_seed)
    n = len(configurations) * seeds
    decay = np.exp(-np.arange(n_evals) / 3.0)
    metrics = np.empty((n, n_evals, len(names)), np.float32)
    for m, name in enumerate(names):
        if name == "control_distance":
            values = 149 * (1 - decay)
        elif name in ("control_completion", "accuracy_1step"):
            values = 1 - decay
        else:
            values = 0.1 + 0.7 * decay
        metrics[:, :, m] = values + 0.02 * rng.standard_normal((n, n_evals))
    config_id = np.repeat(np.arange(len(configurations)), seeds)
    seed = np.tile(np.arange(seeds), len(configurations))
    passes = 100 * np.arange(1, n_evals + 1)
    return results.metrics_arrays(metrics, names, passes, config_id, seed, configurations)


def grid_configurations(horizons=(1, 10), hiddens=(20, 40), logs=(1, 10)) -> list[dict]:
    return [
        {"horizon": h, "hidden": n, "train_logs": k}
        for h, n, k in itertools.product(horizons, hiddens, logs)
    ]


ALT_CONFIGURATIONS = [{"horizon": 1, "hidden": 4}, {"horizon": 9, "hidden": 4}]


def write_folder(folder: Path, arrays: dict) -> Path:
    results.atomic_write_npz(folder / "metrics.npz", **arrays)
    return folder


def assert_png(path: Path) -> None:
    assert path.is_file(), path
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 10_000, f"{path} is suspiciously small ({len(data)} bytes)"


def panel_lines(ax) -> list:
    return [line for line in ax.get_lines() if len(line.get_xdata()) > 0]


def test_grid_world_writes_three_pngs(tmp_path):
    folder = write_folder(tmp_path, fake_arrays(grid_configurations(), GRID_NAMES))
    paths = plots.plot_sweep("grid_world", folder)
    assert [p.name for p in paths] == ["training_curves.png", "control.png", "final_errors.png"]
    for path in paths:
        assert path.parent == folder / "figures"
        assert_png(path)


def test_training_curves_layout_matches_configurations():
    confs = grid_configurations(hiddens=(20, 40, 80), logs=(1, 10, 100))
    fig = plots.training_curves_figure(fake_arrays(confs, GRID_NAMES, n_evals=4))
    axes = fig.axes
    assert len(axes) == 6 * 3  # rows (horizon, hidden) x columns (log counts)
    titles = [ax.get_title() for ax in axes]
    assert titles[0] == "horizon 1, 20 hidden, 1 log"
    assert titles[-1] == "horizon 10, 80 hidden, 100 logs"
    for ax in axes:
        assert len(panel_lines(ax)) == 4  # train, test, overlapping, different
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == 4  # 3 seeds: a mean ± std band per curve
    assert len(fig.legends) == 1  # legend once, for the whole figure
    # y shared within a horizon (rows 0-2 and rows 3-5), not across horizons.
    assert axes[0].get_shared_y_axes().joined(axes[0], axes[8])
    assert not axes[0].get_shared_y_axes().joined(axes[0], axes[9])
    assert "std" in fig.get_suptitle()


def test_training_curves_partial_grid_and_nonfinite_runs():
    confs = grid_configurations(horizons=(1,), hiddens=(20, 40), logs=(1, 10))[:3]
    arrays = fake_arrays(confs, GRID_NAMES, seeds=2)
    arrays["metrics"][0, 2, 1] = np.nan  # one seed of config 0: left out of the mean
    arrays["metrics"][5, 1, 0] = np.inf  # both seeds of config 2: nothing to draw
    arrays["metrics"][4, 1, 0] = np.nan
    fig = plots.training_curves_figure(arrays)
    axes = fig.axes
    assert len(axes) == 4  # (40 hidden, 10 logs) was not run: an empty panel says so
    assert len(panel_lines(axes[0])) == 4
    assert np.isfinite(panel_lines(axes[0])[0].get_ydata()).all()
    texts = [t.get_text() for ax in axes for t in ax.texts]
    assert "not in this sweep" in texts and "no finite runs" in texts
    assert "1-2 seeds" in fig.get_suptitle()


def test_control_figure_one_curve_per_configuration():
    confs = grid_configurations(hiddens=(20, 40, 80), logs=(1, 10, 100))
    fig = plots.control_figure(fake_arrays(confs, GRID_NAMES))
    assert len(fig.axes) == 2 * 2  # one row per horizon: distance | completion
    for ax in fig.axes:
        assert len(panel_lines(ax)) == 9  # 3 hidden x 3 log counts
    completion = panel_lines(fig.axes[1])[0].get_ydata()
    assert completion.max() > 1.5  # shown in percent, not as a fraction
    # Colour encodes the hidden size, line style the number of logs.
    lines = panel_lines(fig.axes[0])
    assert len({line.get_color() for line in lines}) == 3
    assert len({line.get_linestyle() for line in lines}) == 3


def test_final_errors_mean_over_seeds():
    confs = grid_configurations()
    arrays = fake_arrays(confs, GRID_NAMES)
    fig = plots.final_errors_figure(arrays)
    assert len(fig.axes) == 2  # one panel per horizon
    first = fig.axes[0]
    # errorbar draws a marker line per point: 3 error sets x 4 configurations of horizon 1
    markers = [line for line in first.get_lines() if line.get_marker() == "o"]
    assert len(markers) == 3 * 4
    test_index = GRID_NAMES.index("test")
    expected = arrays["metrics"][arrays["config_id"] == 0][:, -1, test_index].mean()
    assert markers[0].get_ydata()[0] == pytest.approx(expected, rel=1e-6)


def test_alternating_curves(tmp_path):
    folder = write_folder(tmp_path, fake_arrays(ALT_CONFIGURATIONS, ALT_NAMES, seeds=4))
    paths = plots.plot_sweep("alternating", folder)
    assert [p.name for p in paths] == ["curves.png"]
    assert_png(paths[0])

    fig = plots.alternating_figure(results.load_metrics(folder))
    error_ax, accuracy_ax = fig.axes
    for ax in (error_ax, accuracy_ax):
        assert len(panel_lines(ax)) == 2  # one curve per horizon
    short, long = panel_lines(error_ax)
    assert short.get_label() == "horizon 1"
    assert sum(to_rgb(short.get_color())) < sum(to_rgb(long.get_color()))  # dark = short
    # Accuracy bands are clipped to [0, 1].
    for band in accuracy_ax.collections:
        ys = band.get_paths()[0].vertices[:, 1]
        assert ys.max() <= 1.0 + 1e-9 and ys.min() >= -1e-9


def test_unknown_sweep_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="no figures for sweep 'nope'"):
        plots.plot_sweep("nope", tmp_path)
    assert plots.main(["nope", str(tmp_path)]) == 2


def test_cli_without_metrics_exits_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "jaxloc.plots", "grid_world", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no metrics.npz" in lines[0]
    assert not (tmp_path / "figures").exists()


def test_cli_regenerates_figures(tmp_path, capsys):
    write_folder(tmp_path, fake_arrays(ALT_CONFIGURATIONS, ALT_NAMES, seeds=2))
    assert plots.main(["alternating", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "figures" / "curves.png")
    assert_png(tmp_path / "figures" / "curves.png")


def test_cli_refuses_the_figures_of_another_sweep(tmp_path, capsys):
    write_folder(tmp_path, fake_arrays(ALT_CONFIGURATIONS, ALT_NAMES, seeds=2))
    (tmp_path / "provenance.json").write_text(
        '{"command": "python -m jaxloc.sweep alternating --out run"}'
    )
    assert plots.main(["grid_world", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "holds a run of the alternating sweep" in err, err
    assert f"python -m jaxloc.plots alternating {tmp_path}" in err
    assert not (tmp_path / "figures").exists()
    assert plots.main(["alternating", str(tmp_path)]) == 0


@pytest.mark.parametrize(
    "record, sweep",
    [
        ('{"sweep": "sonar", "command": "python -m jaxloc.sweep sonar"}', "sonar"),
        ('{"command": "python -m jaxloc.sweep --quick alternating --out r"}', "alternating"),
        ('{"command": "python -m jaxloc.sweep sonar --out grid_world"}', None),  # ambiguous
        ('{"command": "python -m jaxloc.localization"}', None),
        ("[]", None),
    ],
)
def test_the_sweep_of_a_folder_comes_from_its_provenance(tmp_path, record, sweep):
    (tmp_path / "provenance.json").write_text(record)
    assert plots.swept_by(tmp_path) == sweep


def test_plots_does_not_import_jax():
    code = "import sys, jaxloc.plots; sys.exit('jax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_every_sweep_has_its_figures():
    """A sweep writes its figures at the end of its run; one without a `PLOTTERS` entry
    would fail there, after the work."""
    from jaxloc.experiments import EXPERIMENTS

    assert set(EXPERIMENTS) <= set(plots.PLOTTERS)
