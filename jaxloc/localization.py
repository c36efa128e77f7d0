"""How much a trained grid-world network knows where it is (protocol §3, "Per-step pictures",
and beyond the thesis: a linear probe).

`python -m jaxloc.localization [--source results/grid_world] [--out DIR] [--force]` reads
the final networks of a finished grid-world run from its checkpoints, regenerates the same
data (same seeds, same keys) and writes to `DIR` (default `SOURCE/localization`):

* `probe.json`, `probe.md`: per configuration, over seeds, the R^2 of a linear probe from
  the hidden layer to the position along the path (ridge regression fit on the network's
  own training logs, scored on the held-out test logs), beside the same probe on the raw
  sensorimotor vector; and the mean online error on the test logs, on the overlapping logs
  before and after they leave the original path, and on the different logs;
* `steps.npz`: per-step traces of the pictured networks (by default seed 0's 40-hidden
  networks trained on 10 logs; `--seed`, `--hidden`, `--train-logs` choose others), for the
  figures (offline error per horizon, online error on three paths, hidden units on six);
* `provenance.json`, and `figures/` drawn by `jaxloc.plots.localization`.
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
from jaxloc.envs import grid_world as gw
from jaxloc.experiments import common
from jaxloc.experiments import grid_world as sweep_module
from jaxloc.models import elman
from jaxloc.runtime import results
from jaxloc.runtime.cli import Parser, UsageError, check_analysis_folder
from jaxloc.runtime.config import ConfigError

RIDGE = 1e-3  # [ours]: per sample, on standardised features; keeps the 1-log fits stable
PICTURE = {"hidden": 40, "train_logs": 10, "seed": 0}  # protocol §3: the pictured networks
PICTURE_PATHS = ("original", "overlapping", "different", "cross", "long_down", "comb")
N_UNITS = 4  # hidden units shown per path


def _design(features, mean, scale):
    standard = (features - mean[None, :]) / scale[None, :]
    return jnp.concatenate([standard, jnp.ones_like(features[:, :1])], axis=1)


def fit_probe(features, target, weight, ridge=RIDGE):
    """Weighted ridge regression with a bias: `features [N, F]`, `target [N]`, `weight [N]`
    (0 drops a sample). Features are standardised on the fitting samples (float32 normal
    equations stay well conditioned). Returns `(mean, scale, coef [F + 1])`."""
    total = jnp.sum(weight)
    mean = weight @ features / total
    scale = jnp.sqrt(weight @ (features - mean[None, :]) ** 2 / total) + 1e-6
    design = _design(features, mean, scale)
    gram = (design * weight[:, None]).T @ design
    penalty = ridge * total * jnp.eye(design.shape[1]).at[-1, -1].set(0.0)  # bias is free
    return mean, scale, jnp.linalg.solve(gram + penalty, (design * weight[:, None]).T @ target)


def probe_error(probe, features, target, weight):
    """`(r2, rmse)` of a fitted probe on the weighted samples."""
    mean, scale, coef = probe
    residual = jnp.sum(weight * (_design(features, mean, scale) @ coef - target) ** 2)
    centre = jnp.sum(weight * target) / jnp.sum(weight)
    r2 = 1.0 - residual / jnp.sum(weight * (target - centre) ** 2)
    return r2, jnp.sqrt(residual / jnp.sum(weight))


def selectivity(hidden, position, weight, n_positions: int):
    """Correlation ratio per hidden unit: the share of its variance explained by the
    position along the path (1: a function of position alone). `hidden [N, H]`,
    `position [N]` int, `weight [N]`."""
    onehot = jax.nn.one_hot(position, n_positions) * weight[:, None]  # [N, P]
    count = onehot.sum(0)
    per_position = (onehot.T @ hidden) / jnp.maximum(count, 1)[:, None]  # [P, H]
    mean = (weight @ hidden) / weight.sum()
    between = count @ (per_position - mean[None, :]) ** 2
    total = weight @ (hidden - mean[None, :]) ** 2
    return between / jnp.maximum(total, 1e-12)


def _flatten(hidden, x, index, length):
    """Steps of a set of logs as samples: `[L, T, ...]` -> `[L*T, ...]` and weights."""
    steps = jnp.arange(x.shape[1])[None, :] < length[:, None]
    return (
        hidden.reshape(-1, hidden.shape[-1]),
        x.reshape(-1, x.shape[-1]),
        index.reshape(-1),
        steps.reshape(-1).astype(jnp.float32),
    )


def network_scores(params, seed_data, train_logs, leaves_at):
    """Probe R^2 (hidden layer and raw input) and mean online errors of one network."""

    def run(x, length):
        preds, hidden = jax.vmap(lambda xl, n: elman.predict_log(params, xl, n))(x, length)
        online = jax.vmap(metrics.online_prediction_error)(preds, x, length)
        return hidden, online

    train_hidden, _ = run(seed_data["train_x"], seed_data["train_len"])
    test_hidden, test_online = run(seed_data["test_x"], seed_data["test_len"])
    h_tr, x_tr, i_tr, w_tr = _flatten(
        train_hidden, seed_data["train_x"], seed_data["train_index"], seed_data["train_len"]
    )
    w_tr = w_tr * (
        jnp.repeat(jnp.arange(seed_data["train_x"].shape[0]), seed_data["train_x"].shape[1])
        < train_logs
    )
    h_te, x_te, i_te, w_te = _flatten(
        test_hidden, seed_data["test_x"], seed_data["test_index"], seed_data["test_len"]
    )
    i_tr, i_te = i_tr.astype(jnp.float32), i_te.astype(jnp.float32)
    r2, cells = probe_error(fit_probe(h_tr, i_tr, w_tr), h_te, i_te, w_te)
    input_r2, input_cells = probe_error(fit_probe(x_tr, i_tr, w_tr), x_te, i_te, w_te)
    scores = {
        "probe_r2": r2,
        "probe_rmse_cells": cells,
        "input_probe_r2": input_r2,
        "input_probe_rmse_cells": input_cells,
        "online_test": jnp.sum(test_online) / jnp.sum(seed_data["test_len"]),
    }
    _, over_online = run(seed_data["overlapping_x"], seed_data["overlapping_len"])
    steps = jnp.arange(over_online.shape[1])[None, :]
    valid = steps < seed_data["overlapping_len"][:, None]
    before = valid & (steps < leaves_at[:, None])
    after = valid & ~before
    scores["online_overlap_shared"] = jnp.sum(over_online * before) / jnp.sum(before)
    scores["online_overlap_left"] = jnp.sum(over_online * after) / jnp.sum(after)
    _, diff_online = run(seed_data["different_x"], seed_data["different_len"])
    scores["online_different"] = jnp.sum(diff_online) / jnp.sum(seed_data["different_len"])
    return scores


def leaving_step(index, length, overlapping, original):
    """First step of an overlapping log whose cell is not on the original path. `index [T]`."""
    on_original = np.array([any((c == o).all() for o in original) for c in overlapping])
    off = (~on_original[np.maximum(index, 0)]) & (np.arange(len(index)) < length)
    return int(np.argmax(off)) if off.any() else int(length)


def check_picture(cfg, picture: dict) -> None:
    """The run must hold a 1-step and a longer network of the pictured size and seed."""
    g = cfg.grid
    if (
        picture["hidden"] not in g.hidden
        or picture["train_logs"] not in g.train_logs
        or not 0 <= picture["seed"] < cfg.sweep.seeds
        or 1 not in g.horizons
        or max(g.horizons) == 1
    ):
        raise ConfigError(
            f"the run has no 1-step and longer-horizon networks with "
            f"{picture['hidden']} hidden units trained on "
            f"{picture['train_logs']} logs for seed {picture['seed']}: nothing "
            "to picture (choose others with --hidden, --train-logs, --seed)"
        )


def analyse(source: Path, picture: dict = PICTURE, progress=None):
    """Scores of every network of the run in `source` and the per-step traces (numpy)."""
    cfg, groups = sweep_module.trained_networks(source)
    check_picture(cfg, picture)
    gp = sweep_module.world_params(cfg.world)
    paths = gw.make_paths(gp)
    data = jax.device_get(sweep_module.make_data(cfg))
    leaves = np.array(
        [
            [leaving_step(i, n, paths["overlapping"], paths["original"]) for i, n in zip(idx, ln)]
            for idx, ln in zip(data["overlapping_index"], data["overlapping_len"])
        ]
    )
    confs = sweep_module.configurations(cfg)

    scores_of = jax.jit(network_scores)
    rows = []
    for g in groups:
        for i, (cid, seed) in enumerate(zip(g["config_id"], g["seed"])):
            params = {k: v[i] for k, v in g["params"].items()}
            seed_data = {k: v[seed] for k, v in data.items() if k != "world"}
            values = scores_of(params, seed_data, confs[cid]["train_logs"], leaves[seed])
            rows.append(
                {
                    "config_id": int(cid),
                    "seed": int(seed),
                    **{k: float(v) for k, v in values.items()},
                }
            )
            if progress:
                progress()
    return cfg, confs, rows, picture_traces(cfg, groups, data, paths, leaves, picture)


def picture_traces(cfg, groups, data, paths, leaves, picture) -> dict[str, np.ndarray]:
    """Per-step traces of the pictured networks (`{"hidden", "train_logs", "seed"}`: its
    1-step and longest-horizon networks) on that seed's first logs."""
    confs = sweep_module.configurations(cfg)
    gp = sweep_module.world_params(cfg.world)
    seed = picture["seed"]
    nets = {}
    for g in groups:
        for i, (cid, s) in enumerate(zip(g["config_id"], g["seed"])):
            c = confs[cid]
            if (s, c["hidden"], c["train_logs"]) == (
                seed,
                picture["hidden"],
                picture["train_logs"],
            ):
                nets[c["horizon"]] = {k: jnp.asarray(v[i]) for k, v in g["params"].items()}
    horizon = max(nets)
    one, many = nets[1], nets[horizon]
    x, n = jnp.asarray(data["test_x"][seed, 0]), int(data["test_len"][seed, 0])
    out = {
        "horizon": np.array(horizon),
        "length": np.array(n),
        "index": data["test_index"][seed, 0],
        **{k: np.array(v) for k, v in picture.items()},
    }
    preds_one, _ = elman.predict_log(one, x, n)
    preds_many, _ = elman.predict_log(many, x, n)
    out["offline_1step_net"] = metrics.offline_prediction_error(preds_one, x, n)
    out["offline_terms"] = metrics.offline_error_terms(preds_many, x, n) / horizon  # shares
    out["first_term_of_long_net"] = metrics.offline_error_terms(preds_many, x, n)[:, 0]
    for name in ("test", "overlapping", "different"):
        xs, ns = jnp.asarray(data[f"{name}_x"][seed, 0]), int(data[f"{name}_len"][seed, 0])
        preds, _ = elman.predict_log(many, xs, ns)
        out[f"online_{name}"] = metrics.online_prediction_error(preds, xs, ns)
        out[f"length_{name}"] = np.array(ns)
    out["overlap_leaves_at"] = np.array(leaves[seed, 0])
    original = paths["original"]
    out["turns"] = np.flatnonzero(np.any(np.diff(np.diff(original, axis=0), axis=0), axis=1)) + 1

    # Units: the most position-specific by correlation ratio over the seed's test logs.
    _, hidden = jax.vmap(lambda xl, ln: elman.predict_log(many, xl, ln))(
        jnp.asarray(data["test_x"][seed]), jnp.asarray(data["test_len"][seed])
    )
    h, _, index, weight = _flatten(
        hidden,
        jnp.asarray(data["test_x"][seed]),
        jnp.asarray(data["test_index"][seed]),
        jnp.asarray(data["test_len"][seed]),
    )
    score = selectivity(h, jnp.maximum(index, 0), weight, len(original))
    units = np.argsort(-np.asarray(score))[:N_UNITS]
    out["units"], out["unit_scores"] = units, np.asarray(score)[units]
    out["paths"] = np.array(PICTURE_PATHS)
    world = jnp.asarray(data["world"][seed])
    key = jax.random.fold_in(common.data_key(cfg.sweep.root_seed, seed), 7)
    for k, name in enumerate(PICTURE_PATHS):
        xs, ns = gw.teacher_log(jax.random.fold_in(key, k), world, paths[name], gp)
        _, hid = elman.predict_log(many, xs, ns)
        out[f"hidden_{name}"] = np.asarray(hid)[:, units]
        out[f"length_path_{name}"] = np.asarray(ns)
    return {k: np.asarray(v) for k, v in out.items()}


SCORES = (
    "probe_r2",
    "probe_rmse_cells",
    "input_probe_r2",
    "input_probe_rmse_cells",
    "online_test",
    "online_overlap_shared",
    "online_overlap_left",
    "online_different",
)


def summarize(confs, rows) -> list[dict]:
    table = []
    for cid, c in enumerate(confs):
        mine = [r for r in rows if r["config_id"] == cid]
        entry = {**c, "seeds": len(mine)}
        for name in SCORES:
            values = np.array([r[name] for r in mine])
            entry[name] = {"mean": float(values.mean()), "std": float(values.std())}
        table.append(entry)
    return table


def markdown(table) -> str:
    header = ["horizon", "hidden", "train_logs", "seeds", *SCORES]
    lines = [
        "Probe: hidden layer -> position along the original path (path index, linear "
        "ridge regression fit on the network's own training logs, scored on its seed's "
        "held-out test logs: R^2 and RMSE in cells); input_probe: the same from the "
        "raw sensorimotor vector. Online errors: mean per step. Mean ± std over seeds.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for e in table:
        cells = [str(e[k]) for k in header[:4]]
        cells += [f"{e[k]['mean']:.3f} ± {e[k]['std']:.2g}" for k in SCORES]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = Parser(prog="python -m jaxloc.localization", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--source",
        type=Path,
        default=Path("results/grid_world"),
        help="a finished grid-world run (default: results/grid_world of the current folder)",
    )
    parser.add_argument("--out", type=Path, help="default SOURCE/localization")
    parser.add_argument("--force", action="store_true", help="replace earlier results")
    parser.add_argument(
        "--hidden",
        type=int,
        default=PICTURE["hidden"],
        help="hidden size of the pictured networks (default %(default)s)",
    )
    parser.add_argument(
        "--train-logs",
        type=int,
        default=PICTURE["train_logs"],
        help="training logs of the pictured networks (default %(default)s)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=PICTURE["seed"],
        help="seed of the pictured networks (default %(default)s)",
    )
    from tqdm import tqdm

    started = time.perf_counter()
    try:  # every check before the analysis, which takes seconds per network
        args = parser.parse_args(argv)
        out = (args.out or args.source / "localization").resolve()
        check_analysis_folder(out, "probe.json", args.force)
        cfg = sweep_module.check_finished_run(args.source)
        picture = {"hidden": args.hidden, "train_logs": args.train_logs, "seed": args.seed}
        check_picture(cfg, picture)
    except (ConfigError, UsageError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with tqdm(
        total=len(sweep_module.configurations(cfg)) * cfg.sweep.seeds,
        unit="network",
        desc="localization",
        file=sys.stderr,
        mininterval=5,
    ) as bar:
        _, confs, rows, traces = analyse(args.source, picture, progress=lambda: bar.update())
    table = summarize(confs, rows)
    results.atomic_write_json(out / "probe.json", {"configurations": table, "networks": rows})
    results.atomic_write_bytes(out / "probe.md", markdown(table).encode())
    results.atomic_write_npz(out / "steps.npz", **traces)
    results.atomic_write_json(
        out / "provenance.json",
        results.provenance(
            "python -m jaxloc.localization "
            + shlex.join(argv if argv is not None else sys.argv[1:]),
            time.perf_counter() - started,
            source=results.source_run(args.source.resolve()),
        ),
    )
    from jaxloc.plots.localization import plot_localization

    plot_localization(out)
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
