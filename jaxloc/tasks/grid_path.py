"""Following the taught path in the grid world (protocol §3): predictive-control
attempts and Q-learning episodes, with what the reports measure along the path.

The path is used only to report: `distance`, the furthest path index reached while the
robot never left the one-cell (Chebyshev) band around the path (reached: within one
cell of the robot, or with `progress = "on_path"` stood on), and whether that is the last
cell. No policy sees it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxloc.algorithms import control, rl
from jaxloc.envs import grid_world
from jaxloc.models import elman


def path_tables(path: jax.Array, size: int, progress: str = "band") -> tuple[jax.Array, jax.Array]:
    """Per cell of a `size x size` grid: the path index a robot there has reached (-1
    where none), and whether the cell is within one cell (Chebyshev) of `path [N, 2]`.
    `progress` "band": the largest index of a path cell within one cell; "on_path": the
    largest index of the path at that cell. One lookup per step instead of a search."""
    if progress not in grid_world.PROGRESS_RULES:
        raise ValueError(f"progress must be one of {grid_world.PROGRESS_RULES}, got {progress!r}")
    index = jnp.arange(path.shape[0], dtype=jnp.int32)
    on_path = jnp.full((size, size), -1, jnp.int32).at[path[:, 0], path[:, 1]].max(index)
    near = jnp.full((size + 2, size + 2), -1, jnp.int32)  # one cell of margin all round
    for dr in range(3):
        for dc in range(3):
            near = near.at[path[:, 0] + dr, path[:, 1] + dc].max(index)
    near = near[1:-1, 1:-1]
    return (near if progress == "band" else on_path), near >= 0


def band_tracker(path: jax.Array, size: int, progress: str = "band"):
    """`track(following, distance, pos) -> (following, distance)`: the reports' progress
    after the robot reaches `pos` (`path_tables`' rule `progress`)."""
    reached, near_path = path_tables(path, size, progress)

    def track(following, distance, pos):
        following = following & near_path[pos[0], pos[1]]
        return following, jnp.where(
            following, jnp.maximum(distance, reached[pos[0], pos[1]]), distance
        )

    return track


def environment(world, start, gp: grid_world.GridWorldParams):
    """The gymnax environment, its params and its state on `start`."""
    env = grid_world.GridWorld(gp)
    params = env.params_for(world, start, move_prob=gp.move_prob, sensor_noise=gp.sensor_noise)
    return env, params, grid_world.GridEnvState(pos=params.start, time=jnp.int32(0))


def sensor(obs: jax.Array) -> jax.Array:
    """The sensor part of the network's input: the sensed colour itself."""
    return obs


def control_attempt(
    key,
    net,
    world,
    path,
    gp: grid_world.GridWorldParams,
    lookahead: int,
    max_steps: int,
    record: bool = False,
):
    """One predictive-control attempt along `path [N, 2]` from its first cell.

    The attempt runs while the robot is within one cell (Chebyshev) of the path; it ends
    when it leaves, has reached the last cell (`gp.progress`), or after `max_steps`
    moves. `gp.command_chosen` says when the command is chosen
    (`control.predictive_policy`'s `after_sensing`).
    Step `i` splits the key of step `i - 1` into `(key, sense key, move key)`.
    Returns `(distance, completed)`; with `record` (`gp.command_chosen`
    "before_sensing" only) also the drive's log `(x [max_steps + 1, n_in], length)`, laid
    out as `grid_world.teacher_log`'s (the last row is the cell where the drive ended,
    sensed with the next step's key, its command part zero), and its cells
    `[max_steps + 1, 2]` (-1 past `length`).
    """
    path = jnp.asarray(path, jnp.int32)
    last = path.shape[0] - 1
    env, params, state = environment(world, path[0], gp)
    after_sensing = gp.command_chosen == "after_sensing"
    if record and after_sensing:
        raise ValueError("a recorded attempt lays out its log with command_chosen before_sensing")
    policy, p_state = control.predictive_policy(
        net,
        env,
        params,
        sensor,
        lookahead,
        grid_world.direction(path[0], path[1]),
        after_sensing=after_sensing,
    )
    if record:
        n_in = elman.shapes(net)[0]
        policy, p_state = control.recording(
            policy, p_state, env, params, state, sensor, n_in, max_steps + 1
        )
    band = band_tracker(path, gp.size, gp.progress)

    def track(stats, t, state, info):
        following, distance = band(*stats, state.pos)
        return (following, distance), following & (distance < last)

    start = band(jnp.bool_(True), jnp.int32(0), path[0])
    keys_at = control.chained_keys(key, max_steps + 1)  # one more: the last row's sensing
    (_, distance), steps, final, p_state = control.rollout(
        env,
        params,
        state,
        policy,
        p_state,
        keys_at,
        track,
        start,
        start[0] & (start[1] < last),
        max_steps,
    )
    if not record:
        return distance, distance == last
    obs = env.observe(keys_at(steps)[0], final, None, params)
    last_row = jnp.concatenate([sensor(obs), jnp.zeros(env.num_actions, jnp.float32)])
    x = p_state[1].at[steps].set(last_row)
    cells = p_state[2].pos.at[steps].set(final.pos)
    cells = jnp.where(jnp.arange(max_steps + 1)[:, None] <= steps, cells, -1)
    return distance, distance == last, x, steps + 1, cells


def control_scores(
    key, net, world, path, gp, attempts: int, lookahead: int = 1, max_steps: int = 180
):
    """`attempts` independent attempts (vmapped): `(mean distance, completion fraction)`."""
    keys = jax.random.split(key, attempts)
    distance, completed = jax.vmap(
        lambda k: control_attempt(k, net, world, path, gp, lookahead, max_steps)
    )(keys)
    return distance.mean(), completed.mean()


def q_episode(
    key,
    q,
    velocity,
    net,
    world,
    path,
    gp: grid_world.GridWorldParams,
    agent: rl.Agent,
    best,
    explore,
    learn,
    max_steps: int,
    end_on_error=True,
):
    """One Q-learning episode from the path's first cell (`rl.q_episode`).

    Exploration (`explore`) follows `rl.epsilon(step, best)`. The episode does not end on
    leaving or finishing the path, nor, without `end_on_error`, on the error limit.
    Returns `(q, velocity, stats)`: `stats` holds `distance`, `completed` (the last cell
    reached while following), `moved` (cells moved) and `steps`.
    """
    path = jnp.asarray(path, jnp.int32)
    last = path.shape[0] - 1
    env, params, state = environment(world, path[0], gp)
    band = band_tracker(path, gp.size, gp.progress)

    def track(stats, t, old_state, state, info):
        following, distance = band(stats["following"], stats["distance"], state.pos)
        moved = stats["moved"] + jnp.any(state.pos != old_state.pos).astype(jnp.int32)
        return {"following": following, "distance": distance, "moved": moved}

    task = rl.Task(env=env, params=params, sensor=sensor, track=track)
    stats = {"following": jnp.bool_(True), "distance": jnp.int32(0), "moved": jnp.int32(0)}
    q, velocity, stats, steps, _ = rl.q_episode(
        key,
        q,
        velocity,
        net,
        agent,
        task,
        state,
        stats,
        lambda t: jnp.where(explore, rl.epsilon(t, best, agent), 0.0),
        learn,
        max_steps,
        end_on_error=end_on_error,
    )
    return (
        q,
        velocity,
        {
            "distance": stats["distance"],
            "completed": stats["distance"] == last,
            "moved": stats["moved"],
            "steps": steps,
        },
    )
