"""Pioneer-like differential-drive robot with a 16-transducer sonar ring (protocol §4).

The robot is a circle of radius 0.3 m [ours] driven every `dt` = 100 ms by one of six
commands, each a target (linear, rotational) velocity reached within acceleration limits.
The sonar ring has the Pioneer transducer poses; each transducer is a 15-degree cone cast
as three rays, and reads the nearest wall within 5 m. A scripted teacher drives routes of
waypoints and records the sensorimotor log the anticipation networks learn from.

The dynamics are pure functions, `reset(key, pose, walls, params)` and
`step(key, state, command, walls, params)`, with `flax.struct` dataclasses. Walls are
`[S, 4]` segments (x0, y0, x1, y1) in metres (see `hospital.walls`); poses are
(x, y, heading) with the heading in radians, counter-clockwise from the x axis.
`SonarRobot` wraps them as a gymnax environment
(`gymnax.environments.environment.Environment`, with `SonarEnvParams` and
`SonarEnvState`), so gymnax wrappers and rollout code run on it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from jaxloc.envs import hospital
from jaxloc.envs.robot import RobotEnvironment

STOP, FORWARD, TURN_LEFT, TURN_RIGHT, FORWARD_LEFT, FORWARD_RIGHT = range(6)
N_COMMANDS = 6
N_SONARS = 16
N_MOTOR = 2 + N_COMMANDS
MAX_RANGE = 5.0

# Pioneer sonar ring (protocol §4): (x m, y m, heading deg) in the robot frame, x forward.
_SONAR_DEG = np.array(
    [
        (0.147, 0.136, 90),
        (0.193, 0.119, 50),
        (0.227, 0.079, 30),
        (0.245, 0.027, 10),
        (0.245, -0.027, -10),
        (0.227, -0.079, -30),
        (0.193, -0.119, -50),
        (0.147, -0.136, -90),
        (-0.144, -0.136, -90),
        (-0.189, -0.119, -130),
        (-0.223, -0.079, -150),
        (-0.241, -0.027, -170),
        (-0.241, 0.027, 170),
        (-0.223, 0.079, 150),
        (-0.189, 0.119, 130),
        (-0.144, 0.136, 90),
    ],
    dtype=np.float64,
)
SONAR_POSES = np.concatenate([_SONAR_DEG[:, :2], np.deg2rad(_SONAR_DEG[:, 2:])], axis=1).astype(
    np.float32
)  # [16, 3] (x, y, heading rad)
# A 15-degree cone as three rays: its two edges and its axis.
CONE_OFFSETS = np.deg2rad(np.array([-7.5, 0.0, 7.5])).astype(np.float32)  # [3]
# [ours] A ray passing within this distance (m) of a segment end hits it, so corners and
# rays along a wall's line are never missed through float32 rounding.
ENDPOINT_TOLERANCE = 1e-4


@struct.dataclass
class SonarParams:
    """Robot, sonar and teacher parameters (protocol §4). Shape-defining fields are static.

    [ours] FORWARD_LEFT / FORWARD_RIGHT drive at `arc_speed` while turning at
    `arc_turn_rate` (defaults: the full 0.5 m/s and 0.5 rad/s, a 1 m turning radius).
    Velocity noise is added to the measured velocity every step, before it moves the robot.
    """

    max_log_len: int = struct.field(pytree_node=False, default=600)
    dt: float = 0.1
    forward_speed: float = 0.5  # m/s [ours]; also v_max of the motor vector
    turn_rate: float = 0.5  # rad/s [ours]; also w_max of the motor vector
    arc_speed: float = 0.5  # [ours]
    arc_turn_rate: float = 0.5  # [ours]
    max_accel: float = 0.3  # m/s^2 [ours]
    max_angular_accel: float = 1.74  # rad/s^2 [ours]
    velocity_noise: float = 0.01  # m/s [ours]
    angular_velocity_noise: float = 0.01  # rad/s [ours]
    radius: float = 0.3  # m [ours]
    max_range: float = MAX_RANGE
    range_noise: float = 0.02  # m [ours]
    # [ours] Teacher (waypoint pursuit): turn in place above `teacher_turn` rad of heading
    # error, drive straight below `teacher_straight`, arc in between; steer to a point
    # `teacher_lookahead` m ahead on the current route segment; advance to the next
    # waypoint within max(`teacher_advance`, braking distance) of the current one.
    teacher_turn: float = 0.5
    teacher_straight: float = 0.05
    teacher_lookahead: float = 0.8
    teacher_advance: float = 0.2


@struct.dataclass
class SonarState:
    pose: jax.Array  # [3] (x, y, heading)
    velocity: jax.Array  # [2] measured (v m/s, w rad/s)


def command_targets(params: SonarParams) -> jax.Array:
    """Target (v, w) `[6, 2]` of every command, in command order."""
    v, w = params.forward_speed, params.turn_rate
    va, wa = params.arc_speed, params.arc_turn_rate
    rows = ((0.0, 0.0), (v, 0.0), (0.0, w), (0.0, -w), (va, wa), (va, -wa))
    return jnp.stack(
        [jnp.stack([jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)]) for a, b in rows]
    )


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Angle mapped into [-pi, pi)."""
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _ray_wall_hit(ox, oy, dx, dy, wall):
    """Distance along rays (`[R]` each) to one segment `[4]`, inf where it is missed."""
    ax, ay, bx, by = wall[0], wall[1], wall[2], wall[3]
    ex, ey = bx - ax, by - ay
    wx, wy = ax - ox, ay - oy
    denom = _cross(dx, dy, ex, ey)
    safe = jnp.where(denom == 0, 1.0, denom)
    t = _cross(wx, wy, ex, ey) / safe
    s = _cross(wx, wy, dx, dy) / safe
    interior = (denom != 0) & (t >= 0) & (s >= 0) & (s <= 1)
    inf = jnp.float32(jnp.inf)
    hit = jnp.where(interior, t, inf)
    for px, py in ((ax, ay), (bx, by)):
        rx, ry = px - ox, py - oy
        along = rx * dx + ry * dy
        near = (jnp.abs(_cross(dx, dy, rx, ry)) <= ENDPOINT_TOLERANCE) & (along >= 0)
        hit = jnp.minimum(hit, jnp.where(near, along, inf))
    return hit


def ray_distances(
    origins: jax.Array, angles: jax.Array, walls: jax.Array, max_range: float = MAX_RANGE
) -> jax.Array:
    """Distance along each ray to the nearest wall, at most `max_range`.

    `origins` `[R, 2]`, `angles` `[R]`, `walls` `[S, 4]` -> `[R]`. Exact parametric
    intersection with every segment (no sampling, so zero-thickness walls are never
    missed); segment ends within ENDPOINT_TOLERANCE of a ray also count as hits, which
    covers corners and rays running along a wall's line (parallel rays hit nothing else).
    A `lax.scan` over the walls keeps a running minimum: on CPU it is 3-5x faster for
    large batches than materialising `[R, S]` (benchmarks/envs.py).
    """
    ox, oy = origins[:, 0], origins[:, 1]
    dx, dy = jnp.cos(angles), jnp.sin(angles)

    def body(best, wall):
        return jnp.minimum(best, _ray_wall_hit(ox, oy, dx, dy, wall)), None

    init = jnp.full(angles.shape, max_range, jnp.float32)
    return jax.lax.scan(body, init, walls)[0]


def sonar_rays(pose: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World-frame origins `[48, 2]` and angles `[48]` of the 16 x 3 rays at `pose` `[3]`."""
    sx, sy, sh = (jnp.asarray(SONAR_POSES[:, i]) for i in range(3))
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    ox = pose[0] + c * sx - s * sy
    oy = pose[1] + s * sx + c * sy
    origins = jnp.repeat(jnp.stack([ox, oy], axis=1), CONE_OFFSETS.shape[0], axis=0)
    angles = (pose[2] + sh[:, None] + jnp.asarray(CONE_OFFSETS)[None, :]).reshape(-1)
    return origins, angles


def cast(pose: jax.Array, walls: jax.Array, max_range: float = MAX_RANGE) -> jax.Array:
    """Noise-free sonar ranges `[16]` in metres at `pose` `[3]`: per transducer the nearest
    hit of its three cone rays, `max_range` when nothing is in range."""
    origins, angles = sonar_rays(jnp.asarray(pose, jnp.float32))
    dist = ray_distances(origins, angles, jnp.asarray(walls, jnp.float32), max_range)
    return dist.reshape(N_SONARS, CONE_OFFSETS.shape[0]).min(axis=1)


def sense(key: jax.Array, pose: jax.Array, walls: jax.Array, params: SonarParams) -> jax.Array:
    """Sonar readings `[16]` in [0, 1]: ranges plus Gaussian noise, clipped to
    [0, max_range] [ours], divided by max_range."""
    ranges = cast(pose, walls, params.max_range)
    noisy = ranges + params.range_noise * jax.random.normal(key, (N_SONARS,))
    return jnp.clip(noisy, 0.0, params.max_range) / params.max_range


def _point_segment_distance(px, py, ax, ay, bx, by):
    """Distance from points (px, py) to segments a -> b, all broadcast elementwise."""
    ex, ey = bx - ax, by - ay
    length2 = ex * ex + ey * ey
    u = ((px - ax) * ex + (py - ay) * ey) / jnp.where(length2 == 0, 1.0, length2)
    u = jnp.clip(u, 0.0, 1.0)
    return jnp.hypot(px - (ax + u * ex), py - (ay + u * ey))


def wall_distances(point: jax.Array, walls: jax.Array) -> jax.Array:
    """Distance `[S]` from `point` `[2]` to every wall segment `[S, 4]`."""
    return _point_segment_distance(point[0], point[1], *(walls[:, i] for i in range(4)))


def motion_clearance(start: jax.Array, end: jax.Array, walls: jax.Array) -> jax.Array:
    """Smallest distance between the straight motion `start` -> `end` (`[2]` each) and any
    wall: the robot circle sweeps a wall iff this is below its radius."""
    ax, ay, bx, by = (walls[:, i] for i in range(4))  # [S]
    px0, py0, px1, py1 = start[0], start[1], end[0], end[1]

    def orient(x0, y0, x1, y1, x, y):
        return _cross(x1 - x0, y1 - y0, x - x0, y - y0)

    crosses = (orient(px0, py0, px1, py1, ax, ay) * orient(px0, py0, px1, py1, bx, by) < 0) & (
        orient(ax, ay, bx, by, px0, py0) * orient(ax, ay, bx, by, px1, py1) < 0
    )
    d = jnp.minimum(
        jnp.minimum(
            _point_segment_distance(px0, py0, ax, ay, bx, by),
            _point_segment_distance(px1, py1, ax, ay, bx, by),
        ),
        jnp.minimum(
            _point_segment_distance(ax, ay, px0, py0, px1, py1),
            _point_segment_distance(bx, by, px0, py0, px1, py1),
        ),
    )
    return jnp.where(crosses, 0.0, d).min()


# --------------------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------------------


def move(
    key: jax.Array, state: SonarState, command: jax.Array, walls: jax.Array, params: SonarParams
) -> tuple[SonarState, jax.Array]:
    """One control period: `(state, collided)`.

    The measured velocity moves toward the command's target by at most max acceleration
    x dt, plus Gaussian noise; the pose follows the chord of the arc (midpoint heading).
    If the circle would touch a wall anywhere along that chord, the robot stays at its
    previous pose with zero velocity, so it never ends a step inside a wall.
    """
    target = command_targets(params)[command]
    limit = jnp.stack([params.max_accel, params.max_angular_accel]).astype(jnp.float32)
    limit = limit * params.dt
    noise_std = jnp.stack([params.velocity_noise, params.angular_velocity_noise])
    noise = noise_std.astype(jnp.float32) * jax.random.normal(key, (2,))
    velocity = state.velocity + jnp.clip(target - state.velocity, -limit, limit) + noise
    v, w = velocity[0], velocity[1]
    x, y, theta = state.pose[0], state.pose[1], state.pose[2]
    mid = theta + 0.5 * w * params.dt
    pose = jnp.stack(
        [
            x + v * params.dt * jnp.cos(mid),
            y + v * params.dt * jnp.sin(mid),
            wrap_angle(theta + w * params.dt),
        ]
    )
    collided = motion_clearance(state.pose[:2], pose[:2], walls) < params.radius
    pose = jnp.where(collided, state.pose, pose)
    velocity = jnp.where(collided, jnp.zeros_like(velocity), velocity)
    return SonarState(pose=pose, velocity=velocity), collided


def reset(key: jax.Array, pose: jax.Array, walls: jax.Array, params: SonarParams):
    """Robot at rest at `pose` `[3]` (which must be clear of the walls):
    `(readings [16], state)`."""
    state = SonarState(pose=jnp.asarray(pose, jnp.float32), velocity=jnp.zeros(2, jnp.float32))
    return sense(key, state.pose, walls, params), state


def step(
    key: jax.Array, state: SonarState, command: jax.Array, walls: jax.Array, params: SonarParams
):
    """Gymnax-style step: `(readings [16], state, collided, info)`; readings are sensed at
    the new pose. `collided` tells the caller to record the place (the pose is unchanged)."""
    key_move, key_sense = jax.random.split(key)
    state, collided = move(key_move, state, command, walls, params)
    return sense(key_sense, state.pose, walls, params), state, collided, {}


def motor_vector(velocity: jax.Array, command: jax.Array, params: SonarParams) -> jax.Array:
    """Motor part `[8]` in [0, 1]: v / v_max, (w / w_max + 1) / 2 and the one-hot command.

    [ours] v maps [0, forward_speed] (no command drives backward) and w maps
    [-turn_rate, turn_rate]; noise beyond those ranges is clipped.
    """
    v = jnp.clip(velocity[0] / params.forward_speed, 0.0, 1.0)
    w = jnp.clip(0.5 * (velocity[1] / params.turn_rate + 1.0), 0.0, 1.0)
    return jnp.concatenate([jnp.stack([v, w]), jax.nn.one_hot(command, N_COMMANDS)])


# --------------------------------------------------------------------------------------
# Teacher
# --------------------------------------------------------------------------------------


def teacher_command(
    pose: jax.Array, waypoint_target: jax.Array, params: SonarParams, forward_only: bool = False
) -> jax.Array:
    """Command (int32) steering `pose` `[3]` toward `waypoint_target` `[2]`: turn in place
    for a large heading error (an arc with `forward_only`), arc for a moderate one,
    straight ahead for a small one."""
    delta = waypoint_target - pose[:2]
    error = wrap_angle(jnp.arctan2(delta[1], delta[0]) - pose[2])
    left = error > 0
    turn = jnp.where(left, TURN_LEFT, TURN_RIGHT)
    arc = jnp.where(left, FORWARD_LEFT, FORWARD_RIGHT)
    size = jnp.abs(error)
    if forward_only:
        turn = arc
    return jnp.where(
        size > params.teacher_turn, turn, jnp.where(size > params.teacher_straight, arc, FORWARD)
    ).astype(jnp.int32)


def pursuit_point(position: jax.Array, a: jax.Array, b: jax.Array, lookahead: float) -> jax.Array:
    """Point `[2]` `lookahead` metres past the projection of `position` onto the segment
    a -> b, capped at b: steering to it pulls the robot back onto the route line."""
    seg = b - a
    length = jnp.maximum(jnp.linalg.norm(seg), 1e-6)
    unit = seg / length
    along = jnp.clip(jnp.dot(position - a, unit), 0.0, length)
    return a + jnp.minimum(along + lookahead, length) * unit


def route_start(route: jax.Array) -> jax.Array:
    """Pose `[3]` at the first waypoint facing the second (as `hospital.start_pose`)."""
    delta = route[1] - route[0]
    return jnp.concatenate([route[0], jnp.arctan2(delta[1], delta[0])[None]])


def teacher_log(
    key: jax.Array,
    route: jax.Array,
    walls: jax.Array,
    params: SonarParams,
    start: jax.Array | None = None,
    forward_only: bool = False,
):
    """Teacher drive along `route` `[K, 2]` from `start` (default: `route_start(route)`).

    Returns `(readings [T, 16], motor [T, 8], poses [T, 3], collisions [T] bool, length)`
    with `T = max_log_len`. Row t holds what is sensed at pose t and the command executed
    from t to t+1 (protocol §1). The last row is the first STOP, issued once the final
    waypoint is reached [ours]; rows past `length` are zero; a log that does not finish
    is cut at `max_log_len`.

    `forward_only` drives as protocol §4 says the training route was driven: only
    FORWARD, FORWARD_LEFT and FORWARD_RIGHT, never a turn in place or STOP; its last row
    repeats the command before it [ours].
    """
    route = jnp.asarray(route, jnp.float32)
    walls = jnp.asarray(walls, jnp.float32)
    n_points = route.shape[0]
    pose0 = route_start(route) if start is None else jnp.asarray(start, jnp.float32)

    def body(carry, key_t):
        state, index, done, previous = carry
        key_sense, key_move = jax.random.split(key_t)
        complete = index >= n_points
        a = route[jnp.clip(index - 1, 0, n_points - 1)]
        b = route[jnp.minimum(index, n_points - 1)]
        target = pursuit_point(state.pose[:2], a, b, params.teacher_lookahead)
        last = previous if forward_only else STOP
        command = jnp.where(
            complete, last, teacher_command(state.pose, target, params, forward_only)
        )
        readings = sense(key_sense, state.pose, walls, params)
        motor = motor_vector(state.velocity, command, params)
        row = (readings, motor, state.pose)
        new_state, collided = move(key_move, state, command, walls, params)
        braking = new_state.velocity[0] ** 2 / (2 * params.max_accel)
        near = jnp.linalg.norm(new_state.pose[:2] - b) < jnp.maximum(
            params.teacher_advance, braking
        )
        index = index + (near & ~complete).astype(jnp.int32)
        row = jax.tree.map(lambda r: jnp.where(done, jnp.zeros_like(r), r), row)
        out = (*row, collided & ~done, ~done)
        return (new_state, index, done | complete, command), out

    state = SonarState(pose=pose0, velocity=jnp.zeros(2, jnp.float32))
    keys = jax.random.split(key, params.max_log_len)
    init = (state, jnp.int32(1), jnp.bool_(False), jnp.int32(FORWARD))
    _, (readings, motor, poses, collisions, recorded) = jax.lax.scan(body, init, keys)
    return readings, motor, poses, collisions, recorded.sum().astype(jnp.int32)


# --------------------------------------------------------------------------------------
# gymnax environment
# --------------------------------------------------------------------------------------

N_OBS = N_SONARS + 2


@struct.dataclass
class SonarEnvState(environment.EnvState):
    """State of `SonarRobot`: the robot's pose and measured velocity (as `SonarState`)
    and the steps taken in the episode."""

    pose: jax.Array  # [3] (x, y, heading)
    velocity: jax.Array  # [2] measured (v m/s, w rad/s)
    time: jax.Array  # int32


@struct.dataclass(kw_only=True)
class SonarEnvParams(environment.EnvParams):
    """Parameters of `SonarRobot`: the walls `[S, 4]`, the start pose `[3]`, the robot
    and sonar parameters and the step limit.

    `max_steps_in_episode` defaults to 600, the length of the teacher's logs
    (`SonarParams.max_log_len`). Build them with `SonarRobot.params_for`.
    """

    walls: jax.Array  # [S, 4]
    start: jax.Array  # [3] (x, y, heading)
    robot: SonarParams = struct.field(default_factory=SonarParams)
    max_steps_in_episode: int = 600


class SonarRobot(RobotEnvironment):
    """The sonar robot of protocol §4 as a gymnax environment.

    - Observation: `Box(0, 1, (18,))`: the 16 sonar readings divided by the range
      (`sense`), then the measured velocity scaled as the first two values of
      `motor_vector`: v / forward_speed and (w / turn_rate + 1) / 2, clipped to [0, 1].
    - Actions: `Discrete(6)`: STOP, FORWARD, TURN_LEFT, TURN_RIGHT, FORWARD_LEFT,
      FORWARD_RIGHT (`move`).
    - Reward: always 0; the task reward (from prediction error) belongs to the learner.
    - Collisions: `info["collided"]`; the robot stays where it was with zero velocity and
      the episode goes on.
    - Termination: never. Truncation: after `params.max_steps_in_episode` steps, when
      gymnax's `step` puts the robot back on `params.start`, at rest.

    `step_env` is `transition` (the module's `move`) then `observe` (its `sense`):
    `Environment.step` splits its key into `(key_step, key_reset)`, and `step_env` splits
    `key_step` into `(key_move, key_sense)`, as the module's `step` does. `motor` gives
    the motor part of an anticipation network's input.

    `default_params` holds the hospital floor (`hospital.walls()`), the start of its
    training route (`hospital.start_pose`) and `robot_params`; `params_for(walls, start,
    ...)` builds the parameters for any other floor or start.

    Args:
        robot_params: Robot and sonar parameters of the default parameters
            (`SonarParams()` when None).
    """

    def __init__(self, robot_params: SonarParams | None = None):
        super().__init__()
        self.robot_params = SonarParams() if robot_params is None else robot_params

    @staticmethod
    def params_for(walls: jax.Array, start: jax.Array, **fields) -> SonarEnvParams:
        """Parameters for the wall segments `walls` `[S, 4]` with the robot starting at
        rest at `start` `[3]` (clear of the walls); `fields` override the other
        `SonarEnvParams` defaults (`robot`, `max_steps_in_episode`)."""
        walls = jnp.asarray(walls, jnp.float32)
        start = jnp.asarray(start, jnp.float32)
        if walls.ndim != 2 or walls.shape[1] != 4:
            raise ValueError(f"walls must be [S, 4], got {walls.shape}")
        if start.shape != (3,):
            raise ValueError(f"start must be a pose [3], got {start.shape}")
        return SonarEnvParams(walls=walls, start=start, **fields)

    @property
    def default_params(self) -> SonarEnvParams:
        """The hospital floor, the start of its training route and `robot_params`."""
        start = hospital.start_pose(hospital.routes()["training"])
        return self.params_for(hospital.walls(), start, robot=self.robot_params)

    @staticmethod
    def _observation(readings: jax.Array, velocity: jax.Array, params: SonarEnvParams):
        """Readings `[16]` and the scaled measured velocity: `[18]`."""
        scaled = motor_vector(velocity, jnp.int32(STOP), params.robot)[:2]
        return jnp.concatenate([readings, scaled])

    def transition(self, key: jax.Array, state: SonarEnvState, action, params: SonarEnvParams):
        """The control period of `step_env` without the sensing after it: `(state,
        {"collided": bool})`."""
        robot = SonarState(pose=state.pose, velocity=state.velocity)
        robot, collided = move(key, robot, action, params.walls, params.robot)
        state = SonarEnvState(pose=robot.pose, velocity=robot.velocity, time=state.time + 1)
        return state, {"collided": collided}

    def motor(self, state: SonarEnvState, action, params: SonarEnvParams) -> jax.Array:
        """The motor part `[8]` of the network's input for `action` (`motor_vector`)."""
        return motor_vector(state.velocity, action, params.robot)

    def reset_env(self, key: jax.Array, params: SonarEnvParams):
        """Robot at rest at `params.start` (the module's `reset`): `(obs, state)`."""
        readings, robot = reset(key, params.start, params.walls, params.robot)
        obs = self._observation(readings, robot.velocity, params)
        return obs, SonarEnvState(pose=robot.pose, velocity=robot.velocity, time=jnp.int32(0))

    def observe(self, key: jax.Array, state: SonarEnvState, action, params: SonarEnvParams):
        """Readings sensed with `key` at the robot's pose (`sense`) and its scaled
        measured velocity: `[18]`."""
        del action
        readings = sense(key, state.pose, params.walls, params.robot)
        return self._observation(readings, state.velocity, params)

    def get_obs(self, state: SonarEnvState, params: SonarEnvParams | None = None, key=None):
        """Legacy gymnax hook: `observe` without an action. The sonar is noisy, so it
        needs `key`."""
        if key is None:
            raise ValueError("SonarRobot senses with noise: get_obs needs a key")
        return self.observe(key, state, None, self.default_params if params is None else params)

    def is_terminated(self, state: SonarEnvState, params: SonarEnvParams) -> jax.Array:
        """Never: a collision stops the robot but not the episode, which ends only by the
        step limit."""
        del state, params
        return jnp.bool_(False)

    @property
    def name(self) -> str:
        return "SonarRobot-jaxloc"

    @property
    def num_actions(self) -> int:
        return N_COMMANDS

    def action_space(self, params: SonarEnvParams | None = None) -> spaces.Discrete:
        """The six commands, STOP to FORWARD_RIGHT."""
        del params
        return spaces.Discrete(N_COMMANDS)

    def observation_space(self, params: SonarEnvParams | None = None) -> spaces.Box:
        """16 scaled sonar readings and 2 scaled velocities, all in [0, 1]."""
        del params
        return spaces.Box(0.0, 1.0, (N_OBS,), jnp.float32)
