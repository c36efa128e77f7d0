""" "Follow the route you were taught" with the sonar robot in the hospital, as a gymnax
environment (protocol §4's Q-learning task, for any learner).

The environment wraps the robot, the abstraction network (`autoencoder`) and one trained
anticipation network (fixed). Its observation at step `t` is `(r_t, c_{t-1}, h_{t-1})`,
everything known before the command is chosen, as in `jaxloc.algorithms.rl`: the coded
sonar readings, the motor vector of the last step (zero at the start) and the network's
context. The command `a_t` makes `x_t = (r_t, motor_vector(v_t, a_t))`; the network's
online error `e_t` on it, thresholded (`Thresholds`), is the reward, and `e_t >
end_above` terminates the episode. The step limit truncates it. A collision stops the
robot (the episode goes on). Every episode starts from a pose drawn uniformly from
`params.starts` (one row: a fixed start).

Nothing here knows the route except the reports: `info` carries `distance` (how many of
the route's marks `params.marks` the robot has passed in order, each within
`mark_radius`; `route_marks` puts one in the middle of every leg after the first and one
on the last waypoint), `completed` (every mark passed), `collisions` (steps that hit a
wall), `collided` and `error`. On the training route `distance >= 1` is protocol §4's
"first corner made".
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment

from jaxloc.envs import hospital, sonar
from jaxloc.models import autoencoder, elman
from jaxloc.tasks.anticipation import Expected, FollowTask, Thresholds, thresholded_reward

# Protocol §4's reward: 1 below 0.03, 0.1 up to 0.1875, and 0 and the end above it.
SONAR_THRESHOLDS = Thresholds(good_below=0.03, end_above=0.1875, middle=0.1, end_reward=0.0)


def route_marks(route) -> np.ndarray:
    """`[K - 1, 2]` marks along `route [K, 2]`: the middle of each leg after the first,
    then the last waypoint."""
    route = np.asarray(route, np.float32)
    return np.concatenate([0.5 * (route[1:-1] + route[2:]), route[-1:]])


@struct.dataclass
class SonarFollowState(environment.EnvState):
    """The robot, what the network carries from step to step, and the report counters."""

    pose: jax.Array  # [3] (x, y, heading)
    velocity: jax.Array  # [2] measured (v, w)
    sensed: jax.Array  # [n_code] r_t, coded readings sensed at `pose`
    motor: jax.Array  # [8] c_{t-1}, zero at the start
    hidden: jax.Array  # [H] h_{t-1}, zero at the start
    preds: jax.Array  # [horizon, n_in] P[t-1]
    expected: Expected  # the predictions of x_t, x_{t+1}, ... (the offline error's)
    error: jax.Array  # e_{t-1}, the last step's error
    distance: jax.Array  # int32: marks passed in order
    collisions: jax.Array  # int32: steps that hit a wall
    time: jax.Array  # int32: steps taken


@struct.dataclass(kw_only=True)
class SonarFollowParams(environment.EnvParams):
    """One agent's task: the floor, the starts, the coder and network, the thresholds. All
    are pytree leaves, so agents with different networks (of one shape) batch with
    `jax.vmap`. `marks` and `mark_radius` only measure progress."""

    walls: jax.Array  # [S, 4]
    starts: jax.Array  # [K, 3] poses an episode starts from, drawn uniformly
    coder: autoencoder.Params  # readings [16] -> r_t
    net: elman.Params
    marks: jax.Array  # [M, 2]
    mark_radius: float = 1.0
    thresholds: Thresholds = SONAR_THRESHOLDS
    robot: sonar.SonarParams = struct.field(default_factory=sonar.SonarParams)
    max_steps_in_episode: int = 700


class SonarFollow(FollowTask):
    """The sonar robot with an anticipation network's online error as reward.

    - Observation: `Box(0, 1, (n_code + 8 + H,))`: `r_t`, `c_{t-1}`, `h_{t-1}`.
    - Actions: `Discrete(6)`: STOP, FORWARD, TURN_LEFT, TURN_RIGHT, FORWARD_LEFT,
      FORWARD_RIGHT.
    - Reward: `thresholded_reward(e_t)` (default thresholds: protocol §4's); `e_0 = 0`.
    - Termination: `e_t > thresholds.end_above`. Truncation: `max_steps_in_episode`
      (700, the sonar Q-learning's episode limit).

    `reset_env` splits its key into `(key_start, key_sense)`, `step_env` into
    `(key_move, key_sense)` like `sonar.step`. `SonarFollow(observe_hidden=False)` leaves
    `h_{t-1}` out of the observation; `SonarFollow(reward_error="offline")` thresholds
    the offline error instead.
    """

    n_actions = sonar.N_COMMANDS
    n_motor = sonar.N_MOTOR

    @staticmethod
    def params_for(walls, starts, coder, net, marks, **fields) -> SonarFollowParams:
        """Parameters for the wall segments `walls [S, 4]`, start poses `starts [K, 3]`
        (or one pose `[3]`), the abstraction network `coder`, a network `net` that reads
        its code and the motor vector, and the route's `marks [M, 2]`; `fields` override
        the other `SonarFollowParams` defaults."""
        walls = jnp.asarray(walls, jnp.float32)
        starts = jnp.atleast_2d(jnp.asarray(starts, jnp.float32))
        marks = jnp.asarray(marks, jnp.float32)
        if walls.ndim != 2 or walls.shape[1] != 4:
            raise ValueError(f"walls must be [S, 4], got {walls.shape}")
        if starts.ndim != 2 or starts.shape[1] != 3:
            raise ValueError(f"starts must be poses [K, 3], got {starts.shape}")
        if marks.ndim != 2 or marks.shape[1] != 2 or marks.shape[0] == 0:
            raise ValueError(f"marks must be [M, 2] with M >= 1, got {marks.shape}")
        n_readings, n_code = coder["w_enc"].shape
        if n_readings != sonar.N_SONARS:
            raise ValueError(f"the coder must read {sonar.N_SONARS} ranges, it reads {n_readings}")
        n_in, _, _ = elman.shapes(net)
        if n_in != n_code + sonar.N_MOTOR:
            raise ValueError(
                f"the network must read {n_code + sonar.N_MOTOR} values (code {n_code} and "
                f"motor {sonar.N_MOTOR}), it reads {n_in}"
            )
        return SonarFollowParams(
            walls=walls, starts=starts, coder=coder, net=net, marks=marks, **fields
        )

    @property
    def default_params(self) -> SonarFollowParams:
        """A usable task, as gymnax clients expect: the hospital, the training route's
        start and marks, an untrained abstraction of 8 units (key 0) and an untrained
        80-step network of 80 hidden units (key 1). Real agents use trained networks
        (`params_for`)."""
        route = hospital.routes()["training"]
        coder = autoencoder.init_params(jax.random.key(0), sonar.N_SONARS, 8)
        net = elman.init_params(jax.random.key(1), 8 + sonar.N_MOTOR, 80, 80)
        start = hospital.start_pose(route)
        return self.params_for(hospital.walls(), start, coder, net, route_marks(route))

    def _sense(self, key, pose, params: SonarFollowParams):
        readings = sonar.sense(key, pose, params.walls, params.robot)
        return autoencoder.encode(params.coder, readings)

    def reset_env(self, key: jax.Array, params: SonarFollowParams):
        """At rest on a start drawn from `params.starts`, zero motor vector and context."""
        key_start, key_sense = jax.random.split(key)
        n_in, n_hidden, horizon = elman.shapes(params.net)
        pose = params.starts[jax.random.randint(key_start, (), 0, params.starts.shape[0])]
        state = SonarFollowState(
            pose=pose,
            velocity=jnp.zeros(2, jnp.float32),
            sensed=self._sense(key_sense, pose, params),
            motor=jnp.zeros((sonar.N_MOTOR,), jnp.float32),
            hidden=jnp.zeros((n_hidden,), jnp.float32),
            preds=jnp.zeros((horizon, n_in), jnp.float32),
            expected=Expected.none(horizon, n_in),
            error=jnp.float32(0.0),
            distance=jnp.int32(0),
            collisions=jnp.int32(0),
            time=jnp.int32(0),
        )
        return self._obs(state), state

    def step_env(self, key: jax.Array, state: SonarFollowState, action, params):
        """The network judges `x_t = (r_t, motor_vector(v_t, a_t))`, then the robot moves
        and senses."""
        motor = sonar.motor_vector(state.velocity, action, params.robot)
        x_t = jnp.concatenate([state.sensed, motor])
        hidden, preds, expected, error = self.judge(params.net, x_t, state)
        reward, ends = thresholded_reward(error, params.thresholds)

        key_move, key_sense = jax.random.split(key)
        robot = sonar.SonarState(pose=state.pose, velocity=state.velocity)
        robot, collided = sonar.move(key_move, robot, action, params.walls, params.robot)
        sensed = self._sense(key_sense, robot.pose, params)

        # The reports: the route is used here only.
        n_marks = params.marks.shape[0]
        mark = params.marks[jnp.minimum(state.distance, n_marks - 1)]
        passed = jnp.linalg.norm(robot.pose[:2] - mark) < params.mark_radius
        distance = state.distance + (passed & (state.distance < n_marks)).astype(jnp.int32)
        collisions = state.collisions + collided.astype(jnp.int32)

        state = SonarFollowState(
            pose=robot.pose,
            velocity=robot.velocity,
            sensed=sensed,
            motor=motor,
            hidden=hidden,
            preds=preds,
            expected=expected,
            error=error,
            distance=distance,
            collisions=collisions,
            time=state.time + 1,
        )
        info = {
            "error": error,
            "distance": distance,
            "completed": distance == n_marks,
            "collisions": collisions,
            "collided": collided,
        }
        obs = self._obs(state)
        obs, state = self._apply_transition_gradient_policy(obs, state)
        return obs, state, reward, ends, info

    @property
    def name(self) -> str:
        return "SonarFollow-jaxloc"
