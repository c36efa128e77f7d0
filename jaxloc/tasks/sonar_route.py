"""Following the taught route with the sonar robot (protocol §4): drives by predictive
control or open-loop replay from a start, and Q-learning episodes, with what the reports
measure along the route.

The route is used only to report: the first step within `arrive_radius` of its goal,
collisions and, where asked, the poses driven, and from them how a drive fared at the
first corner (`first_corner`). No policy sees it. The network reads
`x_t = (encoder(readings), motor_vector(velocity, command))`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from jaxloc.algorithms import control, rl
from jaxloc.envs import sonar


def first_corner(poses, steps, route, radius: float) -> dict[str, np.ndarray]:
    """How drives fared at the route's first corner, from their poses `[..., T, 3]` (the
    first `steps [...]` driven): `made` it when they came within `radius` of the second
    leg's middle [ours]; of the others, `went_straight` (the thesis: "went straight
    instead of turning") when they reached the corner, within `radius` along the first
    leg, and at their furthest point along it had turned less than half the corner's
    angle towards the second leg [ours]; the rest turned, or stopped, short of the
    second leg. `ended [..., 2]`: where each drive ended. Host numpy."""
    poses, route = np.asarray(poses, np.float64), np.asarray(route, np.float64)
    steps = np.broadcast_to(np.asarray(steps), poses.shape[:-2])  # one count for all, or each
    driven = np.arange(poses.shape[-2]) < steps[..., None]
    first, second = route[1] - route[0], route[2] - route[1]
    leg_middle = 0.5 * (route[1] + route[2])
    near = np.linalg.norm(poses[..., :2] - leg_middle, axis=-1)
    made = np.where(driven, near, np.inf).min(axis=-1) <= radius
    along = (poses[..., :2] - route[1]) @ (first / np.linalg.norm(first))
    along = np.where(driven, along, -np.inf)
    furthest = along.argmax(axis=-1)
    heading = np.take_along_axis(poses[..., 2], furthest[..., None], axis=-1)[..., 0]
    turn = np.arctan2(second[1], second[0]) - np.arctan2(first[1], first[0])
    turn = np.angle(np.exp(1j * turn))  # the corner's signed angle
    turned = np.angle(np.exp(1j * (heading - np.arctan2(first[1], first[0])))) * np.sign(turn)
    reached = along.max(axis=-1) >= -radius
    last = np.maximum(steps - 1, 0)[..., None, None]
    return {
        "made": made,
        "went_straight": ~made & reached & (turned < 0.5 * abs(turn)),
        "ended": np.take_along_axis(poses[..., :2], last, axis=-2)[..., 0, :],
    }


def environment(walls, start, sp: sonar.SonarParams):
    """The gymnax environment, its params and its state at rest at `start` `[3]`."""
    env = sonar.SonarRobot(sp)
    params = env.params_for(walls, start, robot=sp)
    state = sonar.SonarEnvState(
        pose=params.start, velocity=jnp.zeros(2, jnp.float32), time=jnp.int32(0)
    )
    return env, params, state


def sensor_of(encoder: Callable) -> Callable:
    """The sensor part of the network's input: `encoder` of the observation's readings."""
    return lambda obs: encoder(obs[: sonar.N_SONARS])


def predictive(net, encoder: Callable, lookahead: int, first_command) -> Callable:
    """`make_policy` for `drive`: predictive control with `net` (the teacher's
    `first_command` first)."""

    def make_policy(env, params):
        return control.predictive_policy(
            net, env, params, sensor_of(encoder), lookahead, first_command
        )

    return make_policy


def replay(commands, length) -> Callable:
    """`make_policy` for `drive`: open-loop replay of logged `commands [T]`, STOP after the
    first `length`."""
    return lambda env, params: control.replay_policy(commands, length, sonar.STOP)


def drive(
    key,
    start,
    walls,
    sp: sonar.SonarParams,
    make_policy: Callable,
    goal,
    arrive_radius: float,
    max_steps: int,
):
    """Drive from `start` `[3]` for `max_steps` periods, or until the robot is within
    `arrive_radius` of `goal` `[2]` (then it stays). `make_policy(env, params)` gives the
    `(policy, policy_state)` of `control.rollout`; step `t` senses and moves with the keys
    `split(fold_in(key, t))`.

    Returns `(poses [max_steps, 3], collided [max_steps] bool, arrived_at)`, `arrived_at`
    the first step within the radius (`max_steps` if never); rows after arrival repeat
    the final pose and record no collision.
    """
    env, params, state = environment(walls, start, sp)
    policy, p_state = make_policy(env, params)

    def track(stats, t, state, info):
        here = jnp.linalg.norm(state.pose[:2] - goal) < arrive_radius
        return {
            "poses": stats["poses"].at[t].set(state.pose),
            "collided": stats["collided"].at[t].set(info["collided"]),
            "arrived_at": jnp.where(here, t + 1, stats["arrived_at"]),
        }, ~here

    stats = {
        "poses": jnp.zeros((max_steps, 3), jnp.float32),
        "collided": jnp.zeros((max_steps,), bool),
        "arrived_at": jnp.int32(max_steps),
    }
    stats, steps, final, _ = control.rollout(
        env, params, state, policy, p_state, control.folded_keys(key), track, stats, True, max_steps
    )
    driven = jnp.arange(max_steps)[:, None] < steps
    return jnp.where(driven, stats["poses"], final.pose), stats["collided"], stats["arrived_at"]


def q_episode(
    key,
    q,
    velocity,
    net,
    agent: rl.Agent,
    walls,
    sp: sonar.SonarParams,
    encoder: Callable,
    start,
    goal,
    arrive_radius: float,
    eps,
    learn,
    max_steps: int,
    record_steps: int = 0,
    collision_ends: bool = False,
    replay: rl.Replay | None = None,
    replay_batch: int = 0,
    end_on_error=True,
):
    """One Q-learning episode from rest at `start` `[3]` (`rl.q_episode`, exploration rate
    `eps`; the error limit ends it where `end_on_error`). A collision stops the robot;
    with `collision_ends` it also ends the episode, with reward `agent.end_reward`.
    Returns `(q, velocity, stats, steps, ended_by_error)`; `stats` holds `collisions`
    (steps that hit a wall), `arrived_at` (first step within `arrive_radius` of `goal`,
    -1 if never) and, with `record_steps`, the positions `[record_steps, 2]`, headings
    and collision flags `[record_steps]` after every step. With a `replay` buffer, each step
    also replays `replay_batch` stored transitions and the buffer is returned last
    (`rl.q_episode`)."""
    env, params, state = environment(walls, start, sp)

    def track(stats, t, old_state, state, info):
        here = jnp.linalg.norm(state.pose[:2] - goal) < arrive_radius
        new = {
            "collisions": stats["collisions"] + info["collided"].astype(jnp.int32),
            "arrived_at": jnp.where((stats["arrived_at"] < 0) & here, t + 1, stats["arrived_at"]),
        }
        if record_steps:
            new["positions"] = stats["positions"].at[t].set(state.pose[:2])
            new["headings"] = stats["headings"].at[t].set(state.pose[2])
            new["collided"] = stats["collided"].at[t].set(info["collided"])
        return new

    stats = {"collisions": jnp.int32(0), "arrived_at": jnp.int32(-1)}
    if record_steps:
        stats["positions"] = jnp.tile(state.pose[None, :2], (record_steps, 1))
        stats["headings"] = jnp.full((record_steps,), state.pose[2])
        stats["collided"] = jnp.zeros((record_steps,), bool)
    collided = (lambda info: info["collided"]) if collision_ends else None
    task = rl.Task(env=env, params=params, sensor=sensor_of(encoder), track=track, ends=collided)
    return rl.q_episode(
        key,
        q,
        velocity,
        net,
        agent,
        task,
        state,
        stats,
        lambda t: eps,
        learn,
        max_steps,
        replay=replay,
        replay_batch=replay_batch,
        end_on_error=end_on_error,
    )
