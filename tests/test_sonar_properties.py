"""Property-based checks of the sonar robot (hypothesis): random rooms, poses, commands, keys."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxloc.envs import hospital, sonar

P = sonar.SonarParams()
WALLS = hospital.walls()
ROUTES = hospital.routes()
cast = jax.jit(sonar.cast)


def box_ray(ox, oy, angle, x0, y0, x1, y1) -> float:
    """Distance from a point inside [x0, x1] x [y0, y1] to its boundary along `angle`."""
    dx, dy = np.cos(angle), np.sin(angle)
    ts = [
        (x1 - ox) / dx if dx > 1e-12 else np.inf,
        (x0 - ox) / dx if dx < -1e-12 else np.inf,
        (y1 - oy) / dy if dy > 1e-12 else np.inf,
        (y0 - oy) / dy if dy < -1e-12 else np.inf,
    ]
    return min(ts)


@settings(max_examples=100, deadline=None)
@given(
    x0=st.floats(-20, 20),
    y0=st.floats(-20, 20),
    width=st.floats(0.8, 12),
    height=st.floats(0.8, 12),
    u=st.floats(0, 1),
    v=st.floats(0, 1),
    heading=st.floats(-np.pi, np.pi),
)
def test_ranges_equal_analytic_distances_in_rectangular_rooms(x0, y0, width, height, u, v, heading):
    margin = 0.3  # the robot radius: every transducer (at most 0.25 m out) is inside
    x = x0 + margin + u * (width - 2 * margin)
    y = y0 + margin + v * (height - 2 * margin)
    room = (x0, y0, x0 + width, y0 + height)
    walls = np.array(
        [
            (room[0], room[1], room[2], room[1]),
            (room[2], room[1], room[2], room[3]),
            (room[2], room[3], room[0], room[3]),
            (room[0], room[3], room[0], room[1]),
        ],
        dtype=np.float32,
    )
    pose = np.array([x, y, heading], np.float32)
    got = np.asarray(cast(jnp.asarray(pose), jnp.asarray(walls)))
    # Expected, in float64 from the float32 inputs (the room as the walls store it).
    room = tuple(float(c) for c in (walls[0, 0], walls[0, 1], walls[1, 2], walls[1, 3]))
    px, py, th = (float(c) for c in pose)
    expected = []
    for sx, sy, sh in sonar.SONAR_POSES.astype(np.float64):
        ox, oy = px + np.cos(th) * sx - np.sin(th) * sy, py + np.sin(th) * sx + np.cos(th) * sy
        expected.append(
            min(box_ray(ox, oy, th + sh + o, *room) for o in sonar.CONE_OFFSETS.astype(np.float64))
        )
    expected = np.minimum(expected, sonar.MAX_RANGE)
    assert np.all((got >= 0) & (got <= sonar.MAX_RANGE))
    np.testing.assert_allclose(got, expected, atol=2e-4)


@jax.jit
def walk(key, pose, commands):
    walls = jnp.asarray(WALLS)
    _, state = sonar.reset(key, pose, walls, P)

    def body(state, inputs):
        key, command = inputs
        obs, state, collided, _ = sonar.step(key, state, command, walls, P)
        return state, (state.pose, collided, obs)

    keys = jax.random.split(key, commands.shape[0])
    return jax.lax.scan(body, state, (keys, commands))[1]


def clearance(points: np.ndarray) -> np.ndarray:
    """`[N]` distance from each point to the nearest hospital wall (NumPy, float64)."""
    p = points[:, None, :].astype(np.float64)
    a, b = WALLS[None, :, :2].astype(np.float64), WALLS[None, :, 2:].astype(np.float64)
    e = b - a
    u = np.clip(((p - a) * e).sum(-1) / (e * e).sum(-1), 0, 1)
    return np.linalg.norm(p - (a + u[..., None] * e), axis=-1).min(axis=1)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    name=st.sampled_from(sorted(ROUTES)),
    where=st.floats(0, 1),
    heading=st.floats(-np.pi, np.pi),
    runs=st.lists(st.tuples(st.integers(0, 5), st.integers(1, 40)), min_size=8, max_size=8),
)
def test_robot_never_ends_a_step_inside_a_wall(seed, name, where, heading, runs):
    # Start somewhere on a route (clear of the walls), then hold random commands for
    # random durations, 8 runs cut or padded with FORWARD to 160 steps.
    route = ROUTES[name]
    leg = min(int(where * (len(route) - 1)), len(route) - 2)
    frac = where * (len(route) - 1) - leg
    start = route[leg] + frac * (route[leg + 1] - route[leg])
    commands = np.concatenate([np.full(n, c) for c, n in runs] + [np.ones(160, int)])[:160]
    pose = jnp.array([start[0], start[1], heading], jnp.float32)
    poses, collided, obs = walk(jax.random.key(seed), pose, jnp.asarray(commands, jnp.int32))
    poses, obs = np.asarray(poses), np.asarray(obs)
    assert clearance(poses[:, :2]).min() >= P.radius - 1e-4
    assert np.all((obs >= 0) & (obs <= 1))


_teacher = jax.jit(sonar.teacher_log)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), name=st.sampled_from(sorted(ROUTES)))
def test_every_teacher_log_completes_its_route(seed, name):
    route = ROUTES[name]
    readings, motor, poses, collisions, length = _teacher(
        jax.random.key(seed), jnp.asarray(route), jnp.asarray(WALLS), P
    )
    n = int(length)
    assert n < P.max_log_len and not np.asarray(collisions).any()
    poses, motor = np.asarray(poses), np.asarray(motor)
    assert np.linalg.norm(poses[n - 1, :2] - route[-1]) < 0.5
    assert motor[n - 1, 2 + sonar.STOP] == 1
    assert clearance(poses[:n, :2]).min() >= P.radius
