"""Simulator throughput: grid-world and sonar-robot steps per second, vmapped over batch
sizes, and the sonar robot against a plain-NumPy reference.

    python benchmarks/envs.py            # full run -> results/benchmarks/envs.*
    python benchmarks/envs.py --quick    # seconds, into a temporary folder

A robot-step is one control step of one robot. Grid world: `grid_world.step` (move with
failure probability, noisy colour sensing) vmapped over robots sharing one world. Sonar:
`sonar.step` in the hospital (`hospital.walls()`, 64 segments), i.e. acceleration-limited
noisy velocities, pose integration, the swept-circle collision test against every wall and
`sonar.sense` (16 transducers x 3 rays against every wall, range noise), vmapped over
robots started along the three routes with random headings. Commands are uniformly random
and drawn beforehand (`[steps, batch]`, an input of the timed program). Each timed program
is one jitted `lax.scan` over `steps` steps (steps chosen so a run does a fixed amount of
work), compiled ahead of time (compile time reported separately), run once untimed, then
timed `--repeats` times; throughput = batch x steps / best wall time. Everything runs on
one CPU device, in float32.

The NumPy reference is the sonar step as a researcher would write it: a Python loop over
robots, and per robot over the 16 transducers and 3 rays, each ray intersected with all
walls at once (vectorised over walls, float64), the collision test vectorised over walls
too. It is timed at batch `--numpy-batch` (1,024) over `--numpy-steps` steps; its
noise-free ranges are checked against `sonar.cast` on the same poses (max difference
reported).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import numpy as np

from jaxloc.envs import grid_world, hospital, sonar

NUMPY_BATCH = 1024
DEFAULTS = {
    "batch_sizes": (1, 16, 256, 4096, 65536),
    "repeats": 5,
    "grid_work": 1 << 22,
    "sonar_work": 1 << 18,
    "max_steps": 4096,
    "numpy_batch": NUMPY_BATCH,
    "numpy_steps": 3,
}
QUICK = {
    "batch_sizes": (1, 16),
    "repeats": 1,
    "grid_work": 1 << 10,
    "sonar_work": 1 << 8,
    "max_steps": 64,
    "numpy_batch": 16,
    "numpy_steps": 1,
}


# --------------------------------------------------------------------------------------
# NumPy reference
# --------------------------------------------------------------------------------------


def numpy_cast(pose: np.ndarray, walls: np.ndarray, max_range: float = 5.0) -> np.ndarray:
    """Sonar ranges `[16]` at `pose` `[3]`: loops over transducers and cone rays, each ray
    against all walls at once (parametric ray-segment intersection)."""
    x, y, theta = (float(v) for v in pose)
    a = walls[:, :2].astype(np.float64)
    e = walls[:, 2:].astype(np.float64) - a
    ranges = np.empty(len(sonar.SONAR_POSES))
    for i, (sx, sy, sh) in enumerate(sonar.SONAR_POSES.astype(np.float64)):
        ox = x + np.cos(theta) * sx - np.sin(theta) * sy
        oy = y + np.sin(theta) * sx + np.cos(theta) * sy
        best = max_range
        for offset in sonar.CONE_OFFSETS.astype(np.float64):
            dx, dy = np.cos(theta + sh + offset), np.sin(theta + sh + offset)
            wx, wy = a[:, 0] - ox, a[:, 1] - oy
            denom = dx * e[:, 1] - dy * e[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (wx * e[:, 1] - wy * e[:, 0]) / denom
                s = (wx * dy - wy * dx) / denom
            hit = (denom != 0) & (t >= 0) & (s >= 0) & (s <= 1)
            if hit.any():
                best = min(best, float(t[hit].min()))
        ranges[i] = best
    return ranges


def numpy_clearance(p0: np.ndarray, p1: np.ndarray, walls: np.ndarray) -> float:
    """Smallest distance between the motion p0 -> p1 and any wall (vectorised over walls)."""
    a, b = walls[:, :2].astype(np.float64), walls[:, 2:].astype(np.float64)

    def point_to_segments(p, s0, s1):
        e = s1 - s0
        length2 = (e * e).sum(-1)
        u = np.clip(((p - s0) * e).sum(-1) / np.where(length2 == 0, 1, length2), 0, 1)
        return np.linalg.norm(p - (s0 + u[..., None] * e), axis=-1)

    def orient(s0, s1, p):
        d, q = s1 - s0, p - s0
        return d[..., 0] * q[..., 1] - d[..., 1] * q[..., 0]

    crosses = (orient(p0, p1, a) * orient(p0, p1, b) < 0) & (
        orient(a, b, p0) * orient(a, b, p1) < 0
    )
    d = np.minimum.reduce(
        [
            point_to_segments(p0, a, b),
            point_to_segments(p1, a, b),
            point_to_segments(a, p0[None], p1[None]),
            point_to_segments(b, p0[None], p1[None]),
        ]
    )
    return float(np.where(crosses, 0.0, d).min())


def numpy_step(rng, pose, velocity, command, walls, params: sonar.SonarParams, targets):
    """One sonar step of one robot: `(pose, velocity, readings [16], collided)`."""
    limit = np.array([params.max_accel, params.max_angular_accel]) * params.dt
    noise = np.array([params.velocity_noise, params.angular_velocity_noise])
    new_velocity = (
        velocity
        + np.clip(targets[command] - velocity, -limit, limit)
        + noise * rng.standard_normal(2)
    )
    v, w = new_velocity
    mid = pose[2] + 0.5 * w * params.dt
    new_pose = np.array(
        [
            pose[0] + v * params.dt * np.cos(mid),
            pose[1] + v * params.dt * np.sin(mid),
            (pose[2] + w * params.dt + np.pi) % (2 * np.pi) - np.pi,
        ]
    )
    collided = numpy_clearance(pose[:2], new_pose[:2], walls) < params.radius
    if collided:
        new_pose, new_velocity = pose, np.zeros(2)
    ranges = numpy_cast(new_pose, walls, params.max_range)
    ranges = ranges + params.range_noise * rng.standard_normal(ranges.shape)
    readings = np.clip(ranges, 0, params.max_range) / params.max_range
    return new_pose, new_velocity, readings, collided


def time_numpy(
    poses: np.ndarray, commands: np.ndarray, walls: np.ndarray, params: sonar.SonarParams
) -> dict:
    """Time `numpy_step` over a batch `[B, 3]` for `commands` `[steps, B]`."""
    rng = np.random.default_rng(0)
    targets = np.asarray(sonar.command_targets(params), np.float64)
    poses = poses.astype(np.float64)
    velocities = np.zeros((len(poses), 2))
    times = []
    for step_commands in commands:
        start = time.perf_counter()
        for i, command in enumerate(step_commands):
            poses[i], velocities[i], _, _ = numpy_step(
                rng, poses[i], velocities[i], command, walls, params, targets
            )
        times.append(time.perf_counter() - start)
    best = min(times)
    return {
        "batch": len(poses),
        "steps": len(commands),
        "step_seconds": times,
        "steps_per_second": len(poses) / best,
        "steps_per_second_median": len(poses) / statistics.median(times),
    }


# --------------------------------------------------------------------------------------
# jaxloc programs
# --------------------------------------------------------------------------------------


def grid_program(world, params):
    """`(key, pos [B, 2], actions [steps, B]) -> (pos, checksum)`: a scan of vmapped steps."""

    def one(key, pos, action):
        obs, state, *_ = grid_world.step(key, grid_world.GridWorldState(world, pos), action, params)
        return state.pos, obs.sum()

    def run(key, pos, actions):
        def body(carry, action):
            key, pos = carry
            key, sub = jax.random.split(key)
            pos, obs = jax.vmap(one)(jax.random.split(sub, pos.shape[0]), pos, action)
            return (key, pos), obs.sum()

        (_, pos), sums = jax.lax.scan(body, (key, pos), actions)
        return pos, sums.sum()

    return run


def sonar_program(walls, params):
    """`(key, state [B], commands [steps, B]) -> (state, checksum)`: a scan of vmapped
    `sonar.step` (including `sense`)."""

    def one(key, state, command):
        obs, state, collided, _ = sonar.step(key, state, command, walls, params)
        return state, obs.sum() + collided

    def run(key, state, commands):
        def body(carry, command):
            key, state = carry
            key, sub = jax.random.split(key)
            batch = command.shape[0]
            state, obs = jax.vmap(one)(jax.random.split(sub, batch), state, command)
            return (key, state), obs.sum()

        (_, state), sums = jax.lax.scan(body, (key, state), commands)
        return state, sums.sum()

    return run


def time_jax(run, args, repeats: int) -> dict:
    """Compile `run` ahead of time for `args`, run once, then time `repeats` runs."""
    compiled, compile_seconds = common.compile_ahead(run, args)
    first, times, out = common.time_runs(compiled, args, repeats)
    if not np.isfinite(float(out[1])):
        raise FloatingPointError("non-finite checksum")
    return {"compile_seconds": compile_seconds, "first_run_seconds": first, "run_seconds": times}


def steps_for(batch: int, work: int, max_steps: int) -> int:
    """Scan length for `batch` robots so a run does about `work` robot-steps."""
    return int(max(4, min(max_steps, work // batch)))


def start_poses(batch: int, rng: np.random.Generator) -> np.ndarray:
    """`[batch, 3]` poses on the three routes (clear of the walls), random headings."""
    points = []
    for route in hospital.routes().values():
        for a, b in zip(route[:-1], route[1:]):
            n = int(np.ceil(np.linalg.norm(b - a) / 0.25))
            points.append(a[None] + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
    points = np.concatenate(points)
    chosen = points[rng.integers(0, len(points), batch)]
    return np.concatenate([chosen, rng.uniform(-np.pi, np.pi, (batch, 1))], 1).astype(np.float32)


def with_rate(timing: dict, batch: int, steps: int) -> dict:
    best = min(timing["run_seconds"])
    return {
        "batch": batch,
        "steps": steps,
        **timing,
        "steps_per_second": batch * steps / best,
        "steps_per_second_median": batch * steps / statistics.median(timing["run_seconds"]),
    }


def benchmark(args) -> dict:
    rng = np.random.default_rng(0)
    gp, sp = grid_world.GridWorldParams(), sonar.SonarParams()
    world = grid_world.make_world(jax.random.key(0), gp)
    walls = jnp.asarray(hospital.walls())
    grid_rows, sonar_rows = [], []
    for batch in args.batch_sizes:
        steps = steps_for(batch, args.grid_work, args.max_steps)
        pos = jnp.asarray(rng.integers(0, gp.size, (batch, 2)), jnp.int32)
        actions = jnp.asarray(rng.integers(0, grid_world.N_ACTIONS, (steps, batch)), jnp.int32)
        row = with_rate(
            time_jax(grid_program(world, gp), (jax.random.key(1), pos, actions), args.repeats),
            batch,
            steps,
        )
        grid_rows.append(row)
        print(
            f"grid world batch {batch:>6}: {row['steps_per_second']:12.0f} steps/s "
            f"(compile {row['compile_seconds']:.2f} s)",
            flush=True,
        )
    for batch in args.batch_sizes:
        steps = steps_for(batch, args.sonar_work, args.max_steps)
        state = sonar.SonarState(
            pose=jnp.asarray(start_poses(batch, rng)), velocity=jnp.zeros((batch, 2), jnp.float32)
        )
        commands = jnp.asarray(rng.integers(0, sonar.N_COMMANDS, (steps, batch)), jnp.int32)
        row = with_rate(
            time_jax(sonar_program(walls, sp), (jax.random.key(2), state, commands), args.repeats),
            batch,
            steps,
        )
        sonar_rows.append(row)
        print(
            f"sonar      batch {batch:>6}: {row['steps_per_second']:12.0f} steps/s "
            f"(compile {row['compile_seconds']:.2f} s)",
            flush=True,
        )
    # NumPy reference at its batch, and jaxloc at the same batch in the same run.
    poses = start_poses(args.numpy_batch, rng)
    commands = rng.integers(0, sonar.N_COMMANDS, (args.numpy_steps, args.numpy_batch))
    reference = time_numpy(poses, commands, hospital.walls(), sp)
    print(
        f"numpy      batch {args.numpy_batch:>6}: {reference['steps_per_second']:12.0f} steps/s",
        flush=True,
    )
    same = next((r for r in sonar_rows if r["batch"] == args.numpy_batch), None)
    if same is None:
        steps = steps_for(args.numpy_batch, args.sonar_work, args.max_steps)
        state = sonar.SonarState(
            pose=jnp.asarray(poses), velocity=jnp.zeros((args.numpy_batch, 2), jnp.float32)
        )
        cmds = jnp.asarray(rng.integers(0, sonar.N_COMMANDS, (steps, args.numpy_batch)), jnp.int32)
        same = with_rate(
            time_jax(sonar_program(walls, sp), (jax.random.key(3), state, cmds), args.repeats),
            args.numpy_batch,
            steps,
        )
    check = poses[:64]
    jax_ranges = np.asarray(
        jax.jit(jax.vmap(sonar.cast, in_axes=(0, None)))(jnp.asarray(check), walls)
    )
    np_ranges = np.stack([numpy_cast(p, hospital.walls()) for p in check])
    return {
        "benchmark": "envs",
        "method": " ".join(__doc__.split("\n\n", 2)[2].split()),
        "settings": {
            "quick": args.quick,
            "batch_sizes": list(args.batch_sizes),
            "repeats": args.repeats,
            "grid_work": args.grid_work,
            "sonar_work": args.sonar_work,
            "max_steps": args.max_steps,
            "numpy_batch": args.numpy_batch,
            "numpy_steps": args.numpy_steps,
            "walls": int(walls.shape[0]),
            "rays_per_robot": 48,
        },
        "grid_world": grid_rows,
        "sonar": sonar_rows,
        "numpy_reference": reference,
        "sonar_at_numpy_batch": same,
        "ratio_at_numpy_batch": same["steps_per_second"] / reference["steps_per_second"],
        "max_abs_range_difference_vs_numpy": float(np.abs(jax_ranges - np_ranges).max()),
    }


def to_markdown(result: dict, info: dict, command: str) -> str:
    s = result["settings"]
    rows = []
    for g, so in zip(result["grid_world"], result["sonar"]):
        rows.append(
            [
                g["batch"],
                g["steps"],
                g["steps_per_second"],
                g["compile_seconds"],
                so["steps"],
                so["steps_per_second"],
                so["compile_seconds"],
            ]
        )
    ref, same = result["numpy_reference"], result["sonar_at_numpy_batch"]
    return "\n".join(
        [
            "# Simulators: robot-steps per second\n",
            common.machine_markdown(info, command),
            f"Method: {result['method']}\n",
            f"Best of {s['repeats']} timed runs; {s['walls']} wall segments, "
            f"{s['rays_per_robot']} rays per sonar reading.\n",
            "## jaxloc, vmapped (robot-steps per second; compile seconds separately)\n",
            common.markdown_table(
                [
                    "batch",
                    "grid steps/run",
                    "grid steps/s",
                    "grid compile s",
                    "sonar steps/run",
                    "sonar steps/s",
                    "sonar compile s",
                ],
                rows,
            ),
            f"## Sonar step against NumPy at batch {ref['batch']}\n",
            common.markdown_table(
                ["implementation", "robot-steps/s", "median robot-steps/s"],
                [
                    [
                        "jaxloc (vmap, jit)",
                        same["steps_per_second"],
                        same["steps_per_second_median"],
                    ],
                    [
                        f"NumPy reference ({ref['steps']} steps)",
                        ref["steps_per_second"],
                        ref["steps_per_second_median"],
                    ],
                ],
            ),
            f"Ratio jaxloc / NumPy at batch {ref['batch']}: "
            f"**{result['ratio_at_numpy_batch']:.1f}x**. Max |range difference| between "
            f"`sonar.cast` and the NumPy caster on 64 poses: "
            f"{result['max_abs_range_difference_vs_numpy']:.2g} m.\n",
        ]
    )


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="seconds: batch sizes 1 and 16, NumPy at batch 16, 1 repeat "
        "(writes to a temporary folder unless --out)",
    )
    parser.add_argument("--out", type=Path, help="output folder (default results/benchmarks)")
    count = common.positive_int
    parser.add_argument("--repeats", type=count, help="timed runs (default 5)")
    parser.add_argument(
        "--grid-work", type=count, help="robot-steps per timed grid-world run (default 2**22)"
    )
    parser.add_argument(
        "--sonar-work", type=count, help="robot-steps per timed sonar run (default 2**18)"
    )
    parser.add_argument("--max-steps", type=count, help="longest scan (default 4096)")
    parser.add_argument("--numpy-batch", type=count, help=f"default {NUMPY_BATCH}")
    parser.add_argument("--numpy-steps", type=count, help="default 3")
    args = parser.parse_args(argv)
    common.fill_defaults(args, QUICK if args.quick else DEFAULTS)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    return common.run_and_write(
        "envs", common.output_folder(args.out, args.quick), lambda: benchmark(args), to_markdown
    )


if __name__ == "__main__":
    sys.exit(main())
