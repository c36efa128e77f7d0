"""What the recognition sweeps share: every held-out drive recognised by each seed's bank
of networks (`jaxloc.algorithms.recognition`) and by the nearest-window baseline, summarised over
seeds, and written as `recognition.npz`, `recognition.json` and `recognition.md`.

Drives come as `[paths, drives, T, d]` with their lengths `[paths, drives]`, reference
(training) logs as `[paths, logs, T, d]`; a bank holds one network per path, stacked on
a leading axis in the same path order.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.algorithms import metrics, recognition
from jaxloc.models import elman
from jaxloc.runtime import results

EXTRA_FILES = ("recognition.npz", "recognition.json", "recognition.md")
LAG_TARGET = 10  # steps after the paths part: the target for telling overlapping apart
# Windows whose end accuracy and lag are also reported, beside the configured window.
WINDOW_SCAN = (1, 3, 10, 30, 100, 200)
# Steps relative to the parting at which the share of drives recognised is reported: a
# winner before the paths part says how the networks compare on the shared prefix.
AROUND_PARTING = (-3, 0, 2, 5, 10)


def online_totals(params, x, length):
    """Online error of one network summed over each drive of `x [L, T, d]`: `[L]`."""

    def one(x_log, n):
        preds, _ = elman.predict_log(params, x_log, n)
        return metrics.online_prediction_error(preds, x_log, n).sum()

    return jax.vmap(one)(x, length)


def recognize_seed(
    bank, seed_data, train_logs: int, window: int, baseline_window: int, scan=WINDOW_SCAN
):
    """Bank and baseline recognition of one seed's drives `[paths, drives]`: winners and
    margins `[paths, drives, T]`, the bank's scores along each path's first drive, and per
    window of `scan` the bank's winner at each drive's end and its lead step."""
    drive_x, drive_len = seed_data["drive_x"], seed_data["drive_len"]
    n_paths, n_drives = drive_len.shape
    flat_x = drive_x.reshape(-1, *drive_x.shape[2:])
    flat_len = drive_len.reshape(-1)
    truth = jnp.repeat(jnp.arange(n_paths), n_drives)

    errors = jax.lax.map(lambda a: recognition.online_errors(bank, *a), (flat_x, flat_len))
    n = flat_len[:, None, None]  # [P*D, K, T] below

    def recognised(w):
        scores = recognition.window_means(errors, n, w)
        return scores, jax.vmap(recognition.winner_and_margin)(scores, flat_len)

    scores, (winner, margin) = recognised(window)
    scan_end, scan_lead = [], []
    for w in scan:
        _, (winner_w, _) = recognised(w)
        scan_end.append(winner_w[jnp.arange(winner_w.shape[0]), flat_len - 1])
        scan_lead.append(jax.vmap(recognition.lead_step)(winner_w, flat_len, truth))
    ref_x = seed_data["train_x"][:, :train_logs]
    ref_len = seed_data["train_len"][:, :train_logs]
    ref_label = jnp.repeat(jnp.arange(n_paths), train_logs)
    ref_x, ref_len = ref_x.reshape(-1, *ref_x.shape[2:]), ref_len.reshape(-1)

    def baseline(x, n):
        s = recognition.nearest_window_scores(
            ref_x, ref_len, ref_label, n_paths, x, baseline_window
        )
        return recognition.winner_and_margin(s, n)

    base_winner, base_margin = jax.lax.map(lambda a: baseline(*a), (flat_x, flat_len))
    shape = drive_len.shape
    return {
        "winner": winner.reshape(*shape, -1),
        "margin": margin.reshape(*shape, -1),
        "baseline_winner": base_winner.reshape(*shape, -1),
        "baseline_margin": base_margin.reshape(*shape, -1),
        "trace": scores.reshape(*shape, *scores.shape[1:])[:, 0],  # [paths, K, T]
        "scan_end_winner": jnp.stack(scan_end).reshape(len(scan), *shape),
        "scan_lead_step": jnp.stack(scan_lead).reshape(len(scan), *shape),
    }


def lead_steps(winner, drive_len) -> np.ndarray:
    """`recognition.lead_step` of every drive `[..., paths, drives]`; the truth is the path."""
    truth = np.arange(winner.shape[-3])[:, None]
    lead = jax.vmap(recognition.lead_step)(
        jnp.asarray(winner.reshape(-1, winner.shape[-1])),
        jnp.asarray(drive_len.reshape(-1)),
        jnp.asarray(np.broadcast_to(truth, drive_len.shape).reshape(-1)),
    )
    return np.asarray(lead).reshape(drive_len.shape)


def winner_at(winner, step) -> np.ndarray:
    """The winner of each drive `[..., T]` at its `step [...]`."""
    return np.take_along_axis(winner, step[..., None], axis=-1)[..., 0]


def end_winner(winner, drive_len) -> np.ndarray:
    """The winner at each drive's last step."""
    return winner_at(winner, drive_len - 1)


def accuracy_by_step(winner, drive_len) -> np.ndarray:
    """Fraction of the drives still running at each step whose winner is right: `[T]`,
    NaN where none runs."""
    truth = np.arange(winner.shape[-3])[:, None, None]
    running = np.arange(winner.shape[-1]) < drive_len[..., None]
    right = (winner == truth) & running
    axes = tuple(range(winner.ndim - 1))
    count = running.sum(axes)
    return np.where(count > 0, right.sum(axes) / np.maximum(count, 1), np.nan)


def method_summary(winner, drive_len, parting, paths: tuple[str, ...]) -> dict:
    """End accuracy (per seed and per path), confusion at the end, and the lead lag."""
    n_paths = len(paths)
    truth = np.arange(n_paths)[:, None]
    ends = end_winner(winner, drive_len)  # [seeds, paths, drives]
    right = ends == truth
    lag = lead_steps(winner, drive_len) - parting
    kept = lead_steps(winner, drive_len) < drive_len  # right at the end
    confusion = np.zeros((n_paths, n_paths), np.int64)
    for p in range(n_paths):
        confusion[p] = np.bincount(ends[:, p].ravel(), minlength=n_paths)
    lag = np.where(kept, lag, np.inf)  # never: the last step's winner is wrong
    median_lag = np.median(lag, axis=-1)  # [seeds, paths]
    around = {
        d: winner_at(winner, np.clip(parting + d, 0, drive_len - 1)) == truth
        for d in AROUND_PARTING
    }
    return {
        "end_accuracy": float(right.mean()),
        "end_accuracy_per_seed": [float(v) for v in right.mean(axis=(1, 2))],
        "end_accuracy_by_path": {p: float(right[:, i].mean()) for i, p in enumerate(paths)},
        "confusion": confusion.tolist(),
        "lag": {
            p: {
                "median": finite_or_none(np.median(lag[:, i])),
                "drives_within_target": float((lag[:, i] <= LAG_TARGET).mean()),
                "seeds_median_within_target": int((median_lag[:, i] <= LAG_TARGET).sum()),
            }
            for i, p in enumerate(paths)
        },
        "recognised_around_parting": {
            p: {f"{d:+d}": float(around[d][:, i].mean()) for d in AROUND_PARTING}
            for i, p in enumerate(paths)
        },
    }


def window_scan(found: dict, drive_len, parting, paths: tuple[str, ...], scan) -> list[dict]:
    """The bank's end accuracy and median lag per path for each window of `scan`."""
    truth = np.arange(len(paths))[:, None]
    out = []
    by_window = (np.moveaxis(found[k], 1, 0) for k in ("scan_end_winner", "scan_lead_step"))
    for w, ends, lead in zip(scan, *by_window):  # [seeds, paths, drives] each
        lag = np.where(lead < drive_len, lead - parting, np.inf)
        out.append(
            {
                "window": w,
                "end_accuracy": float((ends == truth).mean()),
                "median_lag": {
                    p: finite_or_none(np.median(lag[:, i])) for i, p in enumerate(paths)
                },
            }
        )
    return out


def analyse(
    out: Path,
    banks: list[tuple[dict, dict]],
    inputs: dict,
    seeded_inputs: bool,
    drive_len: np.ndarray,
    parting: np.ndarray,
    paths: tuple[str, ...],
    window: int,
    baseline_window: int,
    reference_logs: list[int],
    extra: dict[str, np.ndarray],
    scan: tuple[int, ...] = WINDOW_SCAN,
) -> None:
    """Recognise every drive with every bank and with the baseline, then write the files.

    `banks`: per configuration its labels (`{"hidden": ...}`) and its banks of all seeds
    (params `[seeds, paths, ...]`). `inputs`: `drive_x`, `drive_len`, `train_x`,
    `train_len`, with a leading seeds axis when `seeded_inputs`, else shared by every seed.
    `drive_len` and `parting` (the first step past the prefix a drive's path shares with
    another) are `[seeds, paths, drives]`. `reference_logs`: per configuration, the
    training logs per path the baseline matches against (the first ones). `extra`: more
    arrays for `recognition.npz`."""
    arrays = {
        **extra,
        "paths": np.array(paths),
        "drive_len": drive_len,
        "parting_step": parting,
        "window": np.array(window),
        "baseline_window": np.array(baseline_window),
        "window_scan": np.array(scan),
        "running_by_step": (np.arange(inputs["drive_x"].shape[-2]) < drive_len[..., None]).sum(
            (0, 1, 2)
        ),
    }
    summary = {
        "paths": list(paths),
        "window": window,
        "baseline_window": baseline_window,
        "lag_target": LAG_TARGET,
        "configurations": [],
    }
    per_conf = {}
    for (labels, bank), logs in zip(banks, reference_logs):
        run = jax.jit(
            jax.vmap(
                lambda b, d, logs=logs: recognize_seed(b, d, logs, window, baseline_window, scan),
                in_axes=(0, 0 if seeded_inputs else None),
            )
        )
        found = {name: np.asarray(v) for name, v in run(bank, inputs).items()}
        found["lead_step"] = lead_steps(found["winner"], drive_len)
        found["baseline_lead_step"] = lead_steps(found["baseline_winner"], drive_len)
        found["accuracy_by_step"] = accuracy_by_step(found["winner"], drive_len)
        found["baseline_accuracy_by_step"] = accuracy_by_step(found["baseline_winner"], drive_len)
        for name, v in found.items():
            per_conf.setdefault(name, []).append(v)
        summary["configurations"].append(
            {
                **labels,
                "by_window": window_scan(found, drive_len, parting, paths, scan),
                "bank": method_summary(found["winner"], drive_len, parting, paths),
                "baseline": method_summary(found["baseline_winner"], drive_len, parting, paths),
            }
        )
    arrays.update({name: np.stack(v) for name, v in per_conf.items()})
    arrays["trace"] = arrays["trace"][:, 0]  # seed 0: [configs, paths, K, T]
    for label in banks[0][0]:
        arrays[f"config_{label}"] = np.array([labels[label] for labels, _ in banks])
    for name in ("winner", "baseline_winner"):
        arrays[name] = arrays[name].astype(np.int8)
    for name in ("accuracy_by_step", "baseline_accuracy_by_step"):
        arrays[name] = arrays[name].astype(np.float32)
    results.atomic_write_npz(out / "recognition.npz", **arrays)
    results.atomic_write_json(out / "recognition.json", summary)
    results.atomic_write_bytes(out / "recognition.md", markdown(summary).encode())


def markdown(summary: dict) -> str:
    """`recognition.json` as tables: end accuracy, confusion, and the lead lag."""
    paths = summary["paths"]
    lines = [
        "# Recognition of the path by a bank of networks",
        "",
        f"Online error over the last {summary['window']} steps; baseline: nearest "
        f"{summary['baseline_window']}-step window of the training logs. Lag: the step from "
        "which the right path wins to the end, minus the first step past the prefix the "
        f"drive's path shares with another; within target: at most {summary['lag_target']} steps.",
    ]
    for c in summary["configurations"]:
        lines += ["", f"## {heading(c)}", ""]
        lines += ["| | bank | baseline |", "|---|---|---|"]
        for name, key in (("end accuracy", "end_accuracy"),):
            lines.append(f"| {name} | {c['bank'][key]:.3f} | {c['baseline'][key]:.3f} |")
        seeds_bank = c["bank"]["end_accuracy_per_seed"]
        seeds_base = c["baseline"]["end_accuracy_per_seed"]
        lines.append(f"| lowest seed | {min(seeds_bank):.3f} | {min(seeds_base):.3f} |")
        lines += [
            "",
            "| path | end accuracy (bank / baseline) | median lag (bank / baseline) "
            "| drives within target | seeds whose median lag is within target |",
            "|---|---|---|---|---|",
        ]
        for p in paths:
            b, n = c["bank"], c["baseline"]
            lines.append(
                f"| {p} | {b['end_accuracy_by_path'][p]:.3f} / "
                f"{n['end_accuracy_by_path'][p]:.3f} | {lag_text(b['lag'][p]['median'])} / "
                f"{lag_text(n['lag'][p]['median'])} | {b['lag'][p]['drives_within_target']:.2f} / "
                f"{n['lag'][p]['drives_within_target']:.2f} | "
                f"{b['lag'][p]['seeds_median_within_target']} / "
                f"{n['lag'][p]['seeds_median_within_target']} of {len(seeds_bank)} |"
            )
        steps = list(c["bank"]["recognised_around_parting"][paths[0]])
        lines += [
            "",
            "Recognised (bank / baseline) at steps relative to the parting step:",
            "",
            "| path | " + " | ".join(steps) + " |",
            "|---" * (len(steps) + 1) + "|",
        ]
        for p in paths:
            b, n = (c[m]["recognised_around_parting"][p] for m in ("bank", "baseline"))
            lines.append(f"| {p} | " + " | ".join(f"{b[k]:.3f} / {n[k]:.3f}" for k in steps) + " |")
        lines += [
            "",
            "The bank with other windows: end accuracy, and median lag per path:",
            "",
            "| window | end accuracy | " + " | ".join(paths) + " |",
            "|---" * (len(paths) + 2) + "|",
        ]
        for row in c["by_window"]:
            lags = " | ".join(lag_text(row["median_lag"][p]) for p in paths)
            lines.append(f"| {row['window']} | {row['end_accuracy']:.3f} | {lags} |")
        lines += ["", "Confusion of the bank at the end of the drives (rows: true path):", ""]
        lines += ["| | " + " | ".join(paths) + " |", "|---" * (len(paths) + 1) + "|"]
        for p, row in zip(paths, c["bank"]["confusion"]):
            lines.append(f"| {p} | " + " | ".join(str(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def finite_or_none(value) -> float | None:
    """A lag for JSON: None stands for never."""
    return float(value) if np.isfinite(value) else None


def lag_text(value: float | None) -> str:
    return "never" if value is None else f"{value:+.0f}"


def heading(configuration: dict) -> str:
    """'80 hidden, 10 training logs' from a configuration's labels."""
    words = {"hidden": "hidden", "train_logs": "training logs"}
    return ", ".join(
        f"{configuration[label]} {word}" for label, word in words.items() if label in configuration
    )
