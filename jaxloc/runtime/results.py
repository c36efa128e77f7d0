"""Writing and reading a sweep's results folder: atomic files, metrics, summary, provenance.

Layout of `results/NAME/` (written by `jaxloc.sweep`):

* `config.json`     the resolved configuration (checked again on `--resume`)
* `metrics.npz`     `metrics [n_experiments, n_evals, n_metrics]`, `metric_names`,
                    `passes [n_evals]` (counted in `unit`: pass or episode),
                    `config_id`, `seed` `[n_experiments]`, and one
                    `config_<label>` array per configuration label (indexed by config id)
* `summary.json`    final value of every metric per configuration: mean, std, min, max
                    over seeds; experiments with non-finite values
* `summary.md`      the same as a table
* `provenance.json` command, git commit, versions, devices, strategies, timings,
                    `source` (for a sweep that reads another run: which one), and
                    `earlier`: the records of the runs a resumed run continued
* `figures/*.png`   made by `jaxloc.plots`
* `checkpoints/`    orbax checkpoints of the run (not committed)
"""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import numpy as np

# The repository, where jaxloc runs from a checkout of it (an editable install); from an
# installed package, the folder that holds the package, which no commit names.
REPO = Path(__file__).resolve().parents[2]
RESULT_FILES = ("metrics.npz", "summary.json", "summary.md", "provenance.json", "config.json")


def default_folder(sweep_file: Path, quick: bool) -> Path:
    """Where a sweep run writes unless told otherwise: `results/` of the current folder and
    the sweep file's name (`sonar_reduced.toml`: `results/sonar_reduced`), its `quick/` for
    `--quick`."""
    return Path.cwd() / "results" / Path(sweep_file).stem / ("quick" if quick else "")


def source_folder(folder: str | Path) -> Path:
    """The folder of a run that another sweep reads: a relative path is taken from the
    current folder, below which the sweeps write by default."""
    folder = Path(folder)
    return folder if folder.is_absolute() else Path.cwd() / folder


def read_provenance(folder: Path) -> dict:
    """`folder/provenance.json`, or {} where it is missing, unreadable or not a record."""
    try:
        record = json.loads((Path(folder) / "provenance.json").read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return record if isinstance(record, dict) else {}


def source_run(folder: Path) -> dict:
    """The run another sweep reads, as that sweep records it: its folder, and the commit and
    finish time from its `provenance.json` (None where unreadable)."""
    record = read_provenance(folder)
    return {
        "folder": str(folder),
        "git_commit": record.get("git_commit"),
        "finished": record.get("finished"),
    }


def git_commit(repo: Path = REPO) -> str:
    """`git rev-parse HEAD` of the checkout jaxloc runs from, `-dirty` when tracked files
    outside `results/` differ from it: a run that replaces committed results (`--force`)
    still ran the committed code. "unknown" where `repo` is not the top of a git checkout
    (an installed jaxloc, even inside another project's repository) or git is missing."""
    try:
        top, commit = subprocess.run(
            ["git", "rev-parse", "--show-toplevel", "HEAD"],
            cwd=repo,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.splitlines()
        if Path(top).resolve() != Path(repo).resolve():
            return "unknown"
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ".",
                ":(exclude)results",
            ],
            cwd=repo,
            capture_output=True,
            text=True,
        ).stdout.strip()
        return commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


@functools.cache
def imported_commit() -> str:
    """`git_commit()` as it was when this process first asked, early in a run: the code
    it imported, however the checkout changes while it runs (an ablation runs its
    variants one after the other in one process)."""
    return git_commit()


def cpu_model() -> str:
    """The CPU model from /proc/cpuinfo, else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance(command: str, wall_seconds: float, commit: str | None = None, **fields) -> dict:
    """What produced a results folder: command, commit (default: `imported_commit()`,
    the code this process imported), machine, JAX and its devices, time; `fields` are
    added, and may replace `finished` (a run still going has none)."""
    import datetime

    import jax

    return {
        "command": command,
        "git_commit": commit or imported_commit(),
        "finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {
            "node": platform.node(),
            "cpu": cpu_model(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "device_kind": jax.devices()[0].device_kind,  # e.g. the GPU's model
        **fields,
        "wall_seconds": round(wall_seconds, 2),
    }


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, then rename over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are meant to be read by anyone
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def atomic_write_npz(path: Path, **arrays) -> None:
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def metrics_arrays(
    metrics: np.ndarray, metric_names, passes, config_id, seed, configurations, unit: str = "pass"
) -> dict[str, np.ndarray]:
    arrays = {
        "unit": np.array(unit),
        "metrics": metrics.astype(np.float32),
        "metric_names": np.array(metric_names),
        "passes": np.asarray(passes, np.int64),
        "config_id": np.asarray(config_id, np.int32),
        "seed": np.asarray(seed, np.int32),
    }
    for label in configurations[0]:
        arrays[f"config_{label}"] = np.array([c[label] for c in configurations])
    return arrays


def load_metrics(folder: Path) -> dict[str, np.ndarray]:
    with np.load(Path(folder) / "metrics.npz") as f:
        return {k: f[k] for k in f.files}


def configurations_of(arrays: dict) -> list[dict]:
    """Configuration label dicts back from a `metrics.npz`."""
    labels = [k[len("config_") :] for k in arrays if k.startswith("config_") and k != "config_id"]
    n = len(arrays[f"config_{labels[0]}"])
    return [{label: arrays[f"config_{label}"][i].item() for label in labels} for i in range(n)]


def summarize(arrays: dict) -> dict:
    """Final value of each metric per configuration (mean/std/min/max over seeds)."""
    metrics = arrays["metrics"]
    names = [str(n) for n in arrays["metric_names"]]
    confs = configurations_of(arrays)
    finite = np.isfinite(metrics).all(axis=(1, 2))
    per_config = []
    for cid, labels in enumerate(confs):
        rows = (arrays["config_id"] == cid) & finite
        final = metrics[rows, -1, :]
        stats = {}
        for m, name in enumerate(names):
            values = final[:, m]
            stats[name] = (
                {
                    "mean": float(values.mean()),
                    "std": float(values.std()),
                    "min": float(values.min()),
                    "max": float(values.max()),
                }
                if len(values)
                else None
            )
        per_config.append({"config_id": cid, **labels, "seeds": int(rows.sum()), "final": stats})
    faults = [
        {"config_id": int(c), **confs[int(c)], "seed": int(s)}
        for c, s in zip(arrays["config_id"][~finite], arrays["seed"][~finite])
    ]
    return {
        "passes": int(arrays["passes"][-1]),
        "unit": str(arrays.get("unit", "pass")),
        "configurations": per_config,
        "non_finite": faults,
    }


def summary_markdown(summary: dict) -> str:
    confs = summary["configurations"]
    labels = [k for k in confs[0] if k not in ("config_id", "seeds", "final")]
    names = list(confs[0]["final"])
    header = "| " + " | ".join(labels + ["seeds"] + names) + " |"
    unit = summary.get("unit", "pass")
    plural = unit + ("es" if unit.endswith("s") else "s")
    lines = [
        f"Final values after {summary['passes']} {plural}: mean ± std over seeds.",
        "",
        header,
        "|" + "---|" * (len(labels) + 1 + len(names)),
    ]
    for c in confs:
        cells = [str(c[k]) for k in labels] + [str(c["seeds"])]
        for name in names:
            s = c["final"][name]
            cells.append("n/a" if s is None else f"{s['mean']:.4g} ± {s['std']:.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    if summary["non_finite"]:
        lines += ["", "Experiments with non-finite values (excluded above):"]
        lines += [f"- {f}" for f in summary["non_finite"]]
    return "\n".join(lines) + "\n"
