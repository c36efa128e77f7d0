"""Where a sonar network's online error along the teacher's three drives comes from
(protocol §4's online error totals; the fidelity study).

`python -m jaxloc.route_errors [--source results/sonar] [--apart M] [--out DIR]
[--force]` reads the final longest-horizon, largest networks of a finished sonar run
from its checkpoints and regenerates its drives (the same seeds and keys). The online
error of step `i` has three parts (`metrics.online_error_terms`): how far the newest
prediction misses the sensed code, how far it misses the motor part, and how much the
older predictions of the coming steps changed. Each drive is split where it first lies
more than `apart` from every pose of the training drive (the overlapping drive where it
goes straight on at the first corner, the different one near its start). Writes to `DIR`
(default `SOURCE/route_errors`):

* `errors.json`, `errors.md`: per network and drive, the total of each part before and
  after that step, and the mean over networks;
* `steps.npz`: per network, drive and step, the three parts, and each drive's step of
  parting;
* `provenance.json`, and `figures/` drawn by `jaxloc.plots.route_errors`.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.algorithms import metrics
from jaxloc.experiments import sonar as sonar_sweep
from jaxloc.models import elman
from jaxloc.runtime import results
from jaxloc.runtime.cli import Parser, UsageError, check_analysis_folder
from jaxloc.runtime.config import ConfigError

APART = 0.5  # [ours] m from the training drive where another drive has left it
PARTS = ("sensor_miss", "motor_miss", "revisions")
ROUTES = sonar_sweep.ROUTES


def parting_step(poses: np.ndarray, length: int, training: np.ndarray, apart: float) -> int:
    """First step of a drive (`poses [T, >=2]`, its first `length` driven) farther than
    `apart` from every pose of the `training [N, >=2]` drive; `length` if none is."""
    gaps = np.linalg.norm(poses[:length, None, :2] - training[None, :, :2], axis=-1)
    away = gaps.min(axis=1) > apart
    return int(np.argmax(away)) if away.any() else int(length)


def analyse(source: Path, apart: float = APART):
    """The three parts per step of every largest network on every drive: `(network,
    terms {route: [seeds, T, 3]}, lengths {route: int}, parting {route: int})`."""
    cfg, network, rows = sonar_sweep.largest_networks(source)
    data = jax.device_get(sonar_sweep.make_data(cfg))
    n_sensors = cfg.abstraction.code
    lengths = {r: int(data[f"{r}_len"]) for r in ROUTES}
    training = np.asarray(data["training_poses"])[: lengths["training"]]
    parting = {
        r: parting_step(np.asarray(data[f"{r}_poses"]), lengths[r], training, apart) for r in ROUTES
    }

    @jax.jit
    def terms_of(net, x, length):
        preds, _ = elman.predict_log(net, x, length)
        return metrics.online_error_terms(preds, x, length, n_sensors)

    terms = {r: [] for r in ROUTES}
    for i in range(rows["seed"].shape[0]):
        net = jax.tree.map(lambda v, i=i: jnp.asarray(v[i]), rows["net"])
        for r in ROUTES:
            x, length = jnp.asarray(data[f"{r}_x"]), jnp.asarray(data[f"{r}_len"])
            terms[r].append(np.asarray(terms_of(net, x, length)))
    return network, {r: np.stack(v) for r, v in terms.items()}, lengths, parting


def split_totals(terms: np.ndarray, parting: int) -> dict:
    """Totals of one network's parts on one drive (`terms [T, 3]`): before and after
    `parting`, and over the drive."""
    out = {}
    for name, rows in (("shared", terms[:parting]), ("after", terms[parting:]), ("all", terms)):
        out[name] = {p: float(rows[:, k].sum()) for k, p in enumerate(PARTS)}
        out[name]["total"] = float(rows.sum())
    return out


def summarize(terms: dict, lengths: dict, parting: dict) -> dict:
    """Per network and drive the split totals, and their means over networks."""
    per_network = [
        {r: split_totals(terms[r][i], parting[r]) for r in ROUTES}
        for i in range(terms["training"].shape[0])
    ]
    mean = {
        r: {
            part: {
                k: float(np.mean([n[r][part][k] for n in per_network])) for k in (*PARTS, "total")
            }
            for part in ("shared", "after", "all")
        }
        for r in ROUTES
    }
    return {"lengths": lengths, "parting": parting, "mean": mean, "networks": per_network}


def markdown(summary: dict, network: dict, apart: float) -> str:
    lines = [
        f"Online error of the {network['horizon']}-step {network['hidden']}-hidden "
        f"networks along the teacher's drives, in three parts, totals (mean over "
        f"{len(summary['networks'])} networks). A drive's shared part ends at its first "
        f"step farther than {apart} m from every pose of the training drive.",
        "",
        "| drive | part | steps | sensor miss | motor miss | revisions | total | per step |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in ROUTES:
        n, parting = summary["lengths"][r], summary["parting"][r]
        spans = {"shared": parting, "after": n - parting, "all": n}
        for part in ("shared", "after", "all") if parting < n else ("all",):
            m = summary["mean"][r][part]
            steps = spans[part]
            per_step = f"{m['total'] / steps:.4f}" if steps else "–"
            cells = [r, part, str(steps), *(f"{m[p]:.2f}" for p in PARTS), f"{m['total']:.2f}"]
            lines.append("| " + " | ".join([*cells, per_step]) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = Parser(prog="python -m jaxloc.route_errors", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--source",
        type=Path,
        default=Path("results/sonar"),
        help="a finished sonar run (default: results/sonar)",
    )
    parser.add_argument(
        "--apart",
        type=float,
        default=APART,
        help="m from the training drive where a drive has left it (default %(default)s)",
    )
    parser.add_argument("--out", type=Path, help="default SOURCE/route_errors")
    parser.add_argument("--force", action="store_true", help="replace earlier results")

    started = time.perf_counter()
    try:  # every check before the analysis
        args = parser.parse_args(argv)
        if not args.apart > 0:
            raise UsageError(f"--apart must be > 0, got {args.apart}")
        sonar_sweep.check_finished_run(args.source)
        out = (args.out or args.source / "route_errors").resolve()
        check_analysis_folder(out, "errors.json", args.force)
    except (ConfigError, UsageError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    network, terms, lengths, parting = analyse(args.source, args.apart)
    summary = summarize(terms, lengths, parting)
    results.atomic_write_json(
        out / "errors.json", {"network": network, "apart": args.apart, "parts": PARTS, **summary}
    )
    results.atomic_write_bytes(out / "errors.md", markdown(summary, network, args.apart).encode())
    results.atomic_write_npz(
        out / "steps.npz",
        **{f"terms_{r}": terms[r] for r in ROUTES},
        **{f"length_{r}": np.array(lengths[r]) for r in ROUTES},
        **{f"parting_{r}": np.array(parting[r]) for r in ROUTES},
    )
    results.atomic_write_json(
        out / "provenance.json",
        results.provenance(
            "python -m jaxloc.route_errors "
            + shlex.join(argv if argv is not None else sys.argv[1:]),
            time.perf_counter() - started,
            source=results.source_run(args.source.resolve()),
        ),
    )
    from jaxloc.plots.route_errors import plot_route_errors

    plot_route_errors(out)
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
