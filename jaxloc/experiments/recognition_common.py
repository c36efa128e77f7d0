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
INPUTS = ("drive_x", "drive_len", "val_x", "val_len", "train_x", "train_len")  # of `analyse`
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


# The bank's candidate scores: `recognition.online_errors`' score, each as it is and divided
# by the network's own mean error on the validation drives of its path. The one with the
# highest validation accuracy is reported on the test drives.
CANDIDATES = (("online", False), ("newest", False), ("online", True), ("newest", True))


def candidate_name(score: str, calibrated: bool) -> str:
    return f"{score}/calibrated" if calibrated else score


def own_means(errors, length, truth, n_networks: int):
    """Each network's mean step error over the drives of its own path: `[K]` from
    `errors [drives, K, T]`, `length [drives]` and `truth [drives]` (the drives' paths)."""
    own = truth[:, None] == jnp.arange(n_networks)[None, :]  # [drives, K]
    total = jnp.where(own, errors.sum(axis=-1), 0.0).sum(axis=0)
    return total / jnp.where(own, length[:, None], 0).sum(axis=0)


def recognize_seed(
    bank, seed_data, train_logs: int, window: int, baseline_window: int, scan=WINDOW_SCAN
):
    """Bank and baseline recognition of one seed's test drives `[paths, drives]`.

    For each of `CANDIDATES` (axis `C`): the validation drives' end winners are right or
    not (`val_end_right [C, paths, val drives]`), and the test drives' winners and margins
    `[C, paths, drives, T]`, the scores along each path's first drive, and per window of
    `scan` each drive's end winner and lead step. The baseline's nearest-window distance
    is integrated over the configured `window` (`baseline_*`) and over each of `scan`;
    `afresh_*` is the baseline that decides from the window's distance alone."""
    n_paths, n_drives = seed_data["drive_len"].shape
    test_x, test_len, truth = flat_drives(seed_data["drive_x"], seed_data["drive_len"])
    val_x, val_len, val_truth = flat_drives(seed_data["val_x"], seed_data["val_len"])
    ones = jnp.ones(n_paths)

    def scanned(scores, length):
        """Per window of `scan`: the end winners and lead steps of `scores [drives, K, T]`."""
        ends, leads = [], []
        for w in scan:
            winner, _ = jax.vmap(recognition.winner_and_margin)(
                recognition.window_means(scores, length[:, None, None], w), length
            )
            ends.append(winner[jnp.arange(winner.shape[0]), length - 1])
            leads.append(jax.vmap(recognition.lead_step)(winner, length, truth))
        return jnp.stack(ends), jnp.stack(leads)

    def windowed(scores, length):
        means = recognition.window_means(scores, length[:, None, None], window)
        return means, jax.vmap(recognition.winner_and_margin)(means, length)

    per_candidate = {}
    for score in dict.fromkeys(s for s, _ in CANDIDATES):

        def errors(x, length, score=score):
            return jax.lax.map(lambda a: recognition.online_errors(bank, *a, score), (x, length))

        test_errors, val_errors = errors(test_x, test_len), errors(val_x, val_len)
        calibration = own_means(val_errors, val_len, val_truth, n_paths)
        for calibrated in (False, True):
            c = (calibration if calibrated else ones)[None, :, None]
            _, (val_winner, _) = windowed(val_errors / c, val_len)
            val_end = val_winner[jnp.arange(val_winner.shape[0]), val_len - 1]
            means, (winner, margin) = windowed(test_errors / c, test_len)
            scan_end, scan_lead = scanned(test_errors / c, test_len)
            for name, value in (
                ("val_end_right", val_end == val_truth),
                ("winner", winner),
                ("margin", margin),
                ("trace", means.reshape(n_paths, n_drives, *means.shape[1:])[:, 0]),
                ("scan_end_winner", scan_end),
                ("scan_lead_step", scan_lead),
            ):
                per_candidate.setdefault(name, {})[(score, calibrated)] = value

    ref_x = seed_data["train_x"][:, :train_logs]
    ref_len = seed_data["train_len"][:, :train_logs]
    ref_label = jnp.repeat(jnp.arange(n_paths), train_logs)
    ref_x, ref_len = ref_x.reshape(-1, *ref_x.shape[2:]), ref_len.reshape(-1)
    distances = jax.lax.map(
        lambda x: recognition.nearest_window_scores(
            ref_x, ref_len, ref_label, n_paths, x, baseline_window
        ),
        test_x,
    )  # [drives, K, T]
    _, (base_winner, base_margin) = windowed(distances, test_len)
    afresh_winner, afresh_margin = jax.vmap(recognition.winner_and_margin)(distances, test_len)
    base_end, base_lead = scanned(distances, test_len)

    def paths_and_drives(v, leading: int = 0):
        return v.reshape(*v.shape[:leading], n_paths, -1, *v.shape[leading + 1 :])

    found = {name: jnp.stack([by[c] for c in CANDIDATES]) for name, by in per_candidate.items()}
    return {
        "val_end_right": paths_and_drives(found["val_end_right"], 1),
        "winner": paths_and_drives(found["winner"], 1),
        "margin": paths_and_drives(found["margin"], 1),
        "trace": found["trace"],  # [C, paths, K, T]
        "scan_end_winner": paths_and_drives(found["scan_end_winner"], 2),
        "scan_lead_step": paths_and_drives(found["scan_lead_step"], 2),
        "baseline_winner": paths_and_drives(base_winner),
        "baseline_margin": paths_and_drives(base_margin),
        "afresh_winner": paths_and_drives(afresh_winner),
        "afresh_margin": paths_and_drives(afresh_margin),
        "baseline_scan_end_winner": paths_and_drives(base_end, 1),
        "baseline_scan_lead_step": paths_and_drives(base_lead, 1),
    }


def flat_drives(x, length):
    """Drives `[paths, drives, T, d]` as one list: `(x [P*D, T, d], length, truth)`."""
    n_paths, n_drives = length.shape
    truth = jnp.repeat(jnp.arange(n_paths), n_drives)
    return x.reshape(-1, *x.shape[2:]), length.reshape(-1), truth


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


def window_scan(ends, leads, drive_len, parting, paths: tuple[str, ...], scan) -> list[dict]:
    """End accuracy and median lag per path for each window of `scan`, from the end winners
    and lead steps `[seeds, windows, paths, drives]`."""
    truth = np.arange(len(paths))[:, None]
    out = []
    for w, end, lead in zip(scan, np.moveaxis(ends, 1, 0), np.moveaxis(leads, 1, 0)):
        lag = np.where(lead < drive_len, lead - parting, np.inf)
        out.append(
            {
                "window": w,
                "end_accuracy": float((end == truth).mean()),
                "median_lag": {
                    p: finite_or_none(np.median(lag[:, i])) for i, p in enumerate(paths)
                },
            }
        )
    return out


def choose_candidate(val_end_right) -> tuple[int, list[dict]]:
    """The candidate score with the highest accuracy on the validation drives
    (`[seeds, C, paths, drives]`; ties go to the earlier of `CANDIDATES`), and per
    candidate its validation accuracy and on how many seeds it beats the plain online error
    there (paired evidence)."""
    per_seed = val_end_right.mean(axis=(2, 3))  # [seeds, C]
    mean = per_seed.mean(axis=0)
    chosen = int(np.argmax(mean))
    rows = [
        {
            "score": candidate_name(*c),
            "validation_accuracy": float(mean[i]),
            "seeds_above_online": int((per_seed[:, i] > per_seed[:, 0]).sum()),
            "seeds_below_online": int((per_seed[:, i] < per_seed[:, 0]).sum()),
        }
        for i, c in enumerate(CANDIDATES)
    ]
    return chosen, rows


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
    """Recognise every test drive with every bank and with the baseline, then write the
    files. The bank's score is chosen per configuration on the validation drives.

    `banks`: per configuration its labels (`{"hidden": ...}`) and its banks of all seeds
    (params `[seeds, paths, ...]`). `inputs`: `drive_x`, `drive_len` (the test drives),
    `val_x`, `val_len` (the validation drives), `train_x`, `train_len`, with a leading seeds
    axis when `seeded_inputs`, else shared by every seed. `drive_len` and `parting` (the
    first step past the prefix a drive's path shares with another) are the test drives'
    `[seeds, paths, drives]`. `reference_logs`: per configuration, the training logs per
    path the baseline matches against (the first ones). `extra`: more arrays for
    `recognition.npz`."""
    arrays = {
        **extra,
        "paths": np.array(paths),
        "drive_len": drive_len,
        "parting_step": parting,
        "window": np.array(window),
        "baseline_window": np.array(baseline_window),
        "window_scan": np.array(scan),
        "candidates": np.array([candidate_name(*c) for c in CANDIDATES]),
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
        chosen, candidates = choose_candidate(found.pop("val_end_right"))
        for name in ("winner", "margin", "trace", "scan_end_winner", "scan_lead_step"):
            every = found.pop(name)  # [seeds, C, ...]
            found[name] = every[:, chosen]
            if name == "winner":
                for row, winner in zip(candidates, np.moveaxis(every, 1, 0)):
                    row["test"] = method_summary(winner, drive_len, parting, paths)
        for method in ("", "baseline_", "afresh_"):
            found[f"{method}lead_step"] = lead_steps(found[f"{method}winner"], drive_len)
            found[f"{method}accuracy_by_step"] = accuracy_by_step(
                found[f"{method}winner"], drive_len
            )
        found["chosen_candidate"] = np.array(chosen)
        for name, v in found.items():
            per_conf.setdefault(name, []).append(v)
        bank_scan = window_scan(
            found["scan_end_winner"], found["scan_lead_step"], drive_len, parting, paths, scan
        )
        base_scan = window_scan(
            found["baseline_scan_end_winner"],
            found["baseline_scan_lead_step"],
            drive_len,
            parting,
            paths,
            scan,
        )
        for row, base in zip(bank_scan, base_scan):
            row["baseline_end_accuracy"] = base["end_accuracy"]
        summary["configurations"].append(
            {
                **labels,
                "score": candidates[chosen]["score"],
                "candidates": candidates,
                "by_window": bank_scan,
                "bank": method_summary(found["winner"], drive_len, parting, paths),
                "baseline": method_summary(found["baseline_winner"], drive_len, parting, paths),
                "baseline_afresh": method_summary(
                    found["afresh_winner"], drive_len, parting, paths
                ),
            }
        )
    arrays.update({name: np.stack(v) for name, v in per_conf.items()})
    arrays["trace"] = arrays["trace"][:, 0]  # seed 0: [configs, paths, K, T]
    for label in banks[0][0]:
        arrays[f"config_{label}"] = np.array([labels[label] for labels, _ in banks])
    for method in ("", "baseline_", "afresh_"):
        arrays[f"{method}winner"] = arrays[f"{method}winner"].astype(np.int8)
        arrays[f"{method}accuracy_by_step"] = arrays[f"{method}accuracy_by_step"].astype(np.float32)
    results.atomic_write_npz(out / "recognition.npz", **arrays)
    results.atomic_write_json(out / "recognition.json", summary)
    results.atomic_write_bytes(out / "recognition.md", markdown(summary).encode())


def markdown(summary: dict) -> str:
    """`recognition.json` as tables: the scores tried, end accuracy, the lead lag, windows
    and confusion."""
    paths = summary["paths"]
    w = summary["window"]
    lines = [
        "# Recognition of the path by a bank of networks",
        "",
        f"The bank's score over the last {w} steps, chosen on the validation drives; "
        f"baseline: the distance of the last {summary['baseline_window']} steps to the "
        f"nearest such window of the training logs, integrated over the same {w} steps "
        "(afresh: not integrated). Accuracies are on the test drives. Lag: the step from "
        "which the right path wins to the end, minus the first step past the prefix the "
        f"drive's path shares with another; within target: at most {summary['lag_target']} steps.",
    ]
    for c in summary["configurations"]:
        lines += ["", f"## {heading(c)}", ""]
        lines += [
            "| bank's score | validation accuracy | seeds above / below online | test accuracy |",
            "|---|---|---|---|",
        ]
        for row in c["candidates"]:
            mark = " (chosen)" if row["score"] == c["score"] else ""
            lines.append(
                f"| {row['score']}{mark} | {row['validation_accuracy']:.3f} | "
                f"{row['seeds_above_online']} / {row['seeds_below_online']} | "
                f"{row['test']['end_accuracy']:.3f} |"
            )
        lines += ["", "| | bank | baseline | baseline afresh |", "|---|---|---|---|"]
        methods = [c[m] for m in ("bank", "baseline", "baseline_afresh")]
        accuracy = " | ".join(f"{m['end_accuracy']:.3f}" for m in methods)
        lines.append(f"| end accuracy | {accuracy} |")
        lowest = (min(m["end_accuracy_per_seed"]) for m in methods)
        lines.append("| lowest seed | " + " | ".join(f"{v:.3f}" for v in lowest) + " |")
        seeds_bank = c["bank"]["end_accuracy_per_seed"]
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
            "Other windows: end accuracy of the bank and of the baseline integrated over "
            "the same window, and the bank's median lag per path:",
            "",
            "| window | bank | baseline | " + " | ".join(paths) + " |",
            "|---" * (len(paths) + 3) + "|",
        ]
        for row in c["by_window"]:
            lags = " | ".join(lag_text(row["median_lag"][p]) for p in paths)
            lines.append(
                f"| {row['window']} | {row['end_accuracy']:.3f} | "
                f"{row['baseline_end_accuracy']:.3f} | {lags} |"
            )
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
