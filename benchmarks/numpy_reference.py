"""Plain-NumPy reference of the faithful Elman rule and the grid-world teacher (protocol §1, §3).

Written the way a researcher would write it: a Python loop over steps, one update per
step, no JAX and no jaxloc code. It serves two purposes:

* a cross-check of `jaxloc.models.elman`, `jaxloc.algorithms.metrics` and `jaxloc.envs.grid_world`
  (tests/test_numpy_reference.py);
* the per-step baseline that benchmark scripts compare jaxloc against
  (`time_train_step`, ratios measured in one run).

Every function takes a `dtype` (float32 or float64) where arithmetic happens. Random
streams are NumPy's, not JAX's: teacher logs agree with jaxloc in distribution, not bit
for bit.

Run `python benchmarks/numpy_reference.py` for microseconds per training step on the six
grid-world shapes (hidden 20/40/80 x horizon 1/10, n_in 7, a ~158-step log).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

Params = dict[str, np.ndarray]
DTypeLike = type[np.floating] | np.dtype

PARAM_KEYS = ("w_in", "w_ctx", "b_hidden", "w_out", "b_out")

# Grid world (protocol §3). Copies of the constants of jaxloc.envs.grid_world, kept here so
# that this file depends on NumPy only; the tests check that the copies agree.
N_SENSORS = 3
N_ACTIONS = 4
N_IN = N_SENSORS + N_ACTIONS
# UP, DOWN, LEFT, RIGHT as (row, col) displacements; row 0 is the top of the grid.
MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)
UP, DOWN, LEFT, RIGHT = range(4)
START = (1, 1)
# The "original" path: 150 cells, seven turns, as runs of (action, cells moved).
ORIGINAL_RUNS = (
    (RIGHT, 29),
    (DOWN, 29),
    (LEFT, 25),
    (UP, 20),
    (RIGHT, 19),
    (DOWN, 14),
    (LEFT, 10),
    (UP, 3),
)


# --------------------------------------------------------------------------------------
# Elman network and TRAINANTICIPATION
# --------------------------------------------------------------------------------------


def sigmoid(z: np.ndarray) -> np.ndarray:
    """Logistic function, elementwise; keeps the dtype of `z`."""
    return 1.0 / (1.0 + np.exp(-z))


def init_params(
    rng: np.random.Generator,
    n_in: int,
    n_hidden: int,
    horizon: int,
    dtype: DTypeLike = np.float64,
) -> Params:
    """Weights U(-0.1, 0.1) [ours], biases zero.

    Shapes: w_in [n_in, H], w_ctx [H, H], b_hidden [H], w_out [H, horizon*n_in],
    b_out [horizon*n_in].
    """
    n_out = horizon * n_in
    return {
        "w_in": rng.uniform(-0.1, 0.1, (n_in, n_hidden)).astype(dtype),
        "w_ctx": rng.uniform(-0.1, 0.1, (n_hidden, n_hidden)).astype(dtype),
        "b_hidden": np.zeros(n_hidden, dtype),
        "w_out": rng.uniform(-0.1, 0.1, (n_hidden, n_out)).astype(dtype),
        "b_out": np.zeros(n_out, dtype),
    }


def as_dtype(params: dict, dtype: DTypeLike) -> Params:
    """Fresh NumPy copies of a parameter dict (NumPy or JAX arrays) in `dtype`."""
    return {k: np.array(params[k], dtype=dtype) for k in PARAM_KEYS}


def forward(
    params: Params,
    x_t: np.ndarray,
    h_prev: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One step: `x_t [n_in]`, `h_prev [H]` -> `(hidden [H], out [horizon, n_in])`."""
    n_in = params["w_in"].shape[0]
    hidden = sigmoid(x_t @ params["w_in"] + h_prev @ params["w_ctx"] + params["b_hidden"])
    out = sigmoid(hidden @ params["w_out"] + params["b_out"])
    return hidden, out.reshape(-1, n_in)


def step_error(out: np.ndarray, x: np.ndarray, t: int, length: int) -> np.ndarray:
    """`out[j-1] - x[t+j]` for the targets that exist (`t + j < length`), else 0.

    `out [horizon, n_in]`, `x [T, n_in]` -> `[horizon, n_in]`.
    """
    err = np.zeros_like(out)
    for j in range(1, out.shape[0] + 1):
        if t + j < length:
            err[j - 1] = out[j - 1] - x[t + j]
    return err


def backprop(
    params: Params,
    x_t: np.ndarray,
    h_prev: np.ndarray,
    hidden: np.ndarray,
    out: np.ndarray,
    err: np.ndarray,
) -> Params:
    """Gradient of `0.5 * sum(err^2)` w.r.t. the weights; the context is a constant input.

    `x_t [n_in]`, `h_prev [H]`, `hidden [H]`, `out`/`err [horizon, n_in]`.
    """
    delta_out = (err * out * (1.0 - out)).reshape(-1)  # [horizon * n_in]
    delta_hidden = (params["w_out"] @ delta_out) * hidden * (1.0 - hidden)  # [H]
    return {
        "w_in": np.outer(x_t, delta_hidden),
        "w_ctx": np.outer(h_prev, delta_hidden),
        "b_hidden": delta_hidden,
        "w_out": np.outer(hidden, delta_out),
        "b_out": delta_out,
    }


def train_pass(
    params: dict,
    velocity: dict,
    x: np.ndarray,
    length: int,
    lr: float = 1e-3,
    momentum: float = 0.5,
    dtype: DTypeLike = np.float64,
) -> tuple[Params, Params, float]:
    """One TRAINANTICIPATION pass over a log `x [T, n_in]` of `length` valid steps.

    The context starts at zero. At every step `t < length - 1` (those with a target):
    forward, backprop `0.5 * sum_j |out[j-1] - x[t+j]|^2` over `t + j < length`, then
    update at once, `v = momentum * v - lr * g; w = w + v`. Returns fresh
    `(params, velocity, mean_loss)` in `dtype`, `mean_loss` the mean over the updating
    steps (0 if there are none). The inputs are not modified.
    """
    params = as_dtype(params, dtype)
    velocity = as_dtype(velocity, dtype)
    x = np.asarray(x, dtype=dtype)
    scalar = np.dtype(dtype).type
    lr, momentum = scalar(lr), scalar(momentum)
    h_prev = np.zeros_like(params["b_hidden"])
    losses = []
    for t in range(length - 1):
        hidden, out = forward(params, x[t], h_prev)
        err = step_error(out, x, t, length)
        grads = backprop(params, x[t], h_prev, hidden, out, err)
        for k in PARAM_KEYS:
            velocity[k] = momentum * velocity[k] - lr * grads[k]
            params[k] = params[k] + velocity[k]
        losses.append(0.5 * np.sum(err * err))
        h_prev = hidden
    mean_loss = float(np.mean(losses)) if losses else 0.0
    return params, velocity, mean_loss


def predict_log(
    params: dict,
    x: np.ndarray,
    length: int,
    dtype: DTypeLike = np.float64,
) -> tuple[np.ndarray, np.ndarray]:
    """Run a log `x [T, n_in]` from a zero context, no learning.

    Returns `(preds [T, horizon, n_in], hidden [T, H])`, both zero past `length`.
    """
    params = as_dtype(params, dtype)
    x = np.asarray(x, dtype=dtype)
    n_in, n_hidden = params["w_in"].shape
    horizon = params["w_out"].shape[1] // n_in
    preds = np.zeros((x.shape[0], horizon, n_in), dtype)
    hiddens = np.zeros((x.shape[0], n_hidden), dtype)
    h_prev = np.zeros(n_hidden, dtype)
    for t in range(min(length, x.shape[0])):
        h_prev, preds[t] = forward(params, x[t], h_prev)
        hiddens[t] = h_prev
    return preds, hiddens


# --------------------------------------------------------------------------------------
# Prediction errors (protocol §1), literal loops
# --------------------------------------------------------------------------------------


def offline_prediction_error(preds: np.ndarray, x: np.ndarray, length: int) -> np.ndarray:
    """`e_i = sum_{j=1..n, i-j>=0} |x_i - P[i-j, j-1]|^2 / n`.

    `preds [T, n, n_in]`, `x [T, n_in]` -> `[T]`, zero past `length`.
    """
    n = preds.shape[1]
    e = np.zeros(x.shape[0])
    for i in range(length):
        for j in range(1, n + 1):
            if i - j >= 0:
                e[i] += np.sum((x[i] - preds[i - j, j - 1]) ** 2)
        e[i] /= n
    return e


def online_prediction_error(preds: np.ndarray, x: np.ndarray, length: int) -> np.ndarray:
    """`e_0 = 0`; `e_i = (|x_i - P[i-1,0]|^2 + sum_{j=1..n-1} |P[i,j-1] - P[i-1,j]|^2) / n`.

    `preds [T, n, n_in]`, `x [T, n_in]` -> `[T]`, zero past `length`.
    """
    n = preds.shape[1]
    e = np.zeros(x.shape[0])
    for i in range(1, length):
        total = np.sum((x[i] - preds[i - 1, 0]) ** 2)
        for j in range(1, n):
            total += np.sum((preds[i, j - 1] - preds[i - 1, j]) ** 2)
        e[i] = total / n
    return e


# --------------------------------------------------------------------------------------
# Grid world (protocol §3)
# --------------------------------------------------------------------------------------


def path_from_runs(runs: Sequence[tuple[int, int]], start=START) -> np.ndarray:
    """Cells `[N, 2]` (row, col) visited by following `runs` of (action, cells moved)."""
    cells = [np.array(start, dtype=np.int64)]
    for action, n_cells in runs:
        for _ in range(n_cells):
            cells.append(cells[-1] + MOVES[action])
    return np.stack(cells)


def make_world(
    rng: np.random.Generator,
    size: int = 32,
    blur_sigma: float = 2.0,
    dtype: DTypeLike = np.float64,
) -> np.ndarray:
    """Smooth random colours `[size, size, 3]`: uniform noise, separable Gaussian blur
    (reflect padding), each channel stretched to [0, 1]."""
    radius = max(1, int(np.ceil(3 * blur_sigma)))
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (offsets / blur_sigma) ** 2)
    kernel /= kernel.sum()
    image = rng.uniform(size=(size, size, N_SENSORS))
    for axis in (0, 1):
        pad = [(0, 0)] * 3
        pad[axis] = (radius, radius)
        padded = np.pad(image, pad, mode="reflect")
        image = sum(
            w * np.take(padded, np.arange(i, i + size), axis=axis) for i, w in enumerate(kernel)
        )
    low, high = image.min(axis=(0, 1)), image.max(axis=(0, 1))
    return ((image - low) / (high - low)).astype(dtype)


def sense(
    pos: np.ndarray,
    world: np.ndarray,
    rng: np.random.Generator,
    sensor_noise: float,
) -> np.ndarray:
    """Colour `[3]` of the cell at `pos` plus Gaussian noise, clipped to [0, 1]."""
    noisy = world[pos[0], pos[1]] + sensor_noise * rng.standard_normal(N_SENSORS)
    return np.clip(noisy, 0.0, 1.0).astype(world.dtype)


def move(
    pos: np.ndarray,
    action: int,
    rng: np.random.Generator,
    move_prob: float,
    size: int,
) -> np.ndarray:
    """Attempt `action`: succeeds with `move_prob`; a move off the grid is refused."""
    target = pos + MOVES[action]
    inside = bool(np.all((target >= 0) & (target < size)))
    if inside and rng.uniform() < move_prob:
        return target
    return pos


def grid_step(
    pos: np.ndarray,
    action: int,
    world: np.ndarray,
    rng: np.random.Generator,
    move_prob: float = 0.95,
    sensor_noise: float = 0.05,
    size: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Attempt `action` from `pos [2]`, then sense: returns `(new_pos [2], observation [3])`."""
    size = world.shape[0] if size is None else size
    new_pos = move(pos, action, rng, move_prob, size)
    return new_pos, sense(new_pos, world, rng, sensor_noise)


def direction(pos: np.ndarray, target: np.ndarray) -> int:
    """Action that moves from `pos` to the neighbouring cell `target`."""
    return int(np.argmax(np.all(MOVES == target - pos, axis=1)))


def teacher_walk(
    world: np.ndarray,
    path: np.ndarray,
    rng: np.random.Generator,
    move_prob: float = 0.95,
    sensor_noise: float = 0.05,
    max_log_len: int = 200,
    size: int | None = None,
) -> tuple[np.ndarray, int]:
    """Teacher traversal of `path [N, 2]`: returns `(x [max_log_len, 7], length)`.

    Same semantics as `jaxloc.envs.grid_world.teacher_log`: `x_t` = noisy sensor at the
    current cell + one-hot command toward the next path cell, repeated after a failed
    move. The last recorded step is the arrival at the final cell, with a zero command.
    Rows past `length` are zero; a log that would not fit is cut at `max_log_len`.
    """
    path = np.asarray(path, dtype=np.int64)
    last = len(path) - 1
    x = np.zeros((max_log_len, N_IN), world.dtype)
    pos, index, length = path[0], 0, 0
    obs = sense(pos, world, rng, sensor_noise)
    for t in range(max_log_len):
        x[t, :N_SENSORS] = obs
        length = t + 1
        if index == last:
            break  # arrival: zero command, nothing executed after it
        target = path[index + 1]
        action = direction(pos, target)
        x[t, N_SENSORS + action] = 1.0
        pos, obs = grid_step(pos, action, world, rng, move_prob, sensor_noise, size)
        if np.array_equal(pos, target):
            index += 1
    return x, length


# --------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------


def make_teacher_log(seed: int = 0, max_log_len: int = 200) -> tuple[np.ndarray, int]:
    """A grid-world teacher log on the original path (~158 steps), float64."""
    rng = np.random.default_rng(seed)
    world = make_world(rng)
    return teacher_walk(world, path_from_runs(ORIGINAL_RUNS), rng, max_log_len=max_log_len)


def time_train_step(
    n_hidden: int,
    horizon: int,
    dtype: DTypeLike = np.float32,
    passes: int = 3,
    seed: int = 0,
    log: tuple[np.ndarray, int] | None = None,
) -> float:
    """Seconds per training step of the NumPy reference on `log = (x [T, n_in], length)`
    (default: a grid-world teacher log, n_in 7).

    Times `passes` full passes (velocity carried across them) after one untimed warm-up
    pass, and divides by the number of updating steps (`length - 1` per pass).
    """
    x, length = make_teacher_log(seed) if log is None else log
    x = np.asarray(x, dtype)
    params = init_params(np.random.default_rng(seed), x.shape[1], n_hidden, horizon, dtype)
    velocity = {k: np.zeros_like(v) for k, v in params.items()}
    params, velocity, _ = train_pass(params, velocity, x, length, dtype=dtype)  # warm-up
    start = time.perf_counter()
    for _ in range(passes):
        params, velocity, _ = train_pass(params, velocity, x, length, dtype=dtype)
    elapsed = time.perf_counter() - start
    return elapsed / (passes * max(length - 1, 1))


GRID_SHAPES = tuple((h, n) for n in (1, 10) for h in (20, 40, 80))  # (hidden, horizon)


def main(argv: Sequence[str] | None = None) -> None:
    """Print microseconds per training step for the six grid-world shapes."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--passes", type=int, default=3, help="timed passes per shape")
    args = parser.parse_args(argv)
    if args.passes < 1:
        parser.error(f"--passes must be at least 1, got {args.passes}")
    x, length = make_teacher_log()
    print(
        f"NumPy {np.__version__} reference, grid-world log of {length} steps, "
        f"{args.passes} timed passes; microseconds per training step"
    )
    print(f"{'hidden':>6} {'horizon':>7} {'float32':>9} {'float64':>9}")
    for n_hidden, horizon in GRID_SHAPES:
        us = [
            1e6 * time_train_step(n_hidden, horizon, dtype, args.passes)
            for dtype in (np.float32, np.float64)
        ]
        print(f"{n_hidden:>6} {horizon:>7} {us[0]:>9.1f} {us[1]:>9.1f}")


if __name__ == "__main__":
    main()
