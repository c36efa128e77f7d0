"""Hospital map, sonar ray casting, robot dynamics, teacher logs, map figure (protocol §4)."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc.envs import hospital, sonar
from jaxloc.plots.hospital import plot_hospital_map

P = sonar.SonarParams()
WALLS = hospital.walls()
ROUTES = hospital.routes()


def box(x0, y0, x1, y1) -> np.ndarray:
    """The four walls `[4, 4]` of the axis-aligned room [x0, x1] x [y0, y1]."""
    return np.array(
        [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)], dtype=np.float32
    )


def box_ray(ox, oy, angle, x0, y0, x1, y1) -> float:
    """Analytic distance from inside the room to its boundary along `angle` (float64)."""
    dx, dy = np.cos(angle), np.sin(angle)
    ts = []
    if dx > 1e-12:
        ts.append((x1 - ox) / dx)
    if dx < -1e-12:
        ts.append((x0 - ox) / dx)
    if dy > 1e-12:
        ts.append((y1 - oy) / dy)
    if dy < -1e-12:
        ts.append((y0 - oy) / dy)
    return min(ts)


def expected_box_ranges(pose, room, max_range=sonar.MAX_RANGE) -> np.ndarray:
    """Per transducer the min over its three cone rays of `box_ray`, clipped: `[16]`."""
    x, y, th = (float(v) for v in pose)
    out = []
    for sx, sy, sh in SONAR_POSES_64:
        ox = x + np.cos(th) * sx - np.sin(th) * sy
        oy = y + np.sin(th) * sx + np.cos(th) * sy
        out.append(min(box_ray(ox, oy, th + sh + off, *room) for off in CONE_64))
    return np.minimum(np.array(out), max_range)


SONAR_POSES_64 = sonar.SONAR_POSES.astype(np.float64)
CONE_64 = sonar.CONE_OFFSETS.astype(np.float64)
cast = jax.jit(sonar.cast)
rays = jax.jit(sonar.ray_distances)


def ray(origin, angle, walls) -> float:
    return float(
        rays(
            jnp.array([origin], jnp.float32),
            jnp.array([angle], jnp.float32),
            jnp.asarray(walls, jnp.float32),
        )[0]
    )


# ------------------------------------------------------------------ ray casting


def test_square_room_from_the_centre_and_off_centre():
    room = (0.0, 0.0, 4.0, 4.0)
    walls = box(*room)
    centre = cast(jnp.array([2.0, 2.0, 0.0]), walls)
    # Transducer 0 looks straight up from (2.147, 2.136): its axis ray is the shortest.
    assert float(centre[0]) == pytest.approx(4.0 - 2.136, abs=1e-5)
    for pose in ([2.0, 2.0, 0.0], [1.0, 3.2, 0.7], [0.5, 0.6, -2.5], [3.4, 1.1, np.pi / 2]):
        got = np.asarray(cast(jnp.array(pose, jnp.float32), walls))
        np.testing.assert_allclose(got, expected_box_ranges(pose, room), atol=1e-4)


def test_edge_ray_of_a_cone_gives_the_reading():
    # Heading 0 at the centre of a 4 m room: transducer 3 sits at (2.245, 2.027) with its
    # axis at 10 deg; its -7.5 deg edge (2.5 deg) reaches the east wall first.
    got = float(cast(jnp.array([2.0, 2.0, 0.0]), box(0, 0, 4, 4))[3])
    assert got == pytest.approx((4.0 - 2.245) / np.cos(np.deg2rad(2.5)), abs=1e-4)


def test_rays_along_a_wall():
    walls = box(0, 0, 4, 4)
    assert ray((1.0, 1.0), 0.0, walls) == pytest.approx(3.0, abs=1e-5)  # parallel to y=0
    # pi/2 in float32 has cos != 0: still exactly the distance to the top wall.
    assert ray((1.0, 1.0), np.pi / 2, walls) == pytest.approx(3.0, abs=1e-5)
    assert ray((3.0, 2.0), np.pi, walls) == pytest.approx(3.0, abs=1e-5)
    # Collinear with a segment ahead: hits its near end.
    assert ray((-1.0, 0.0), 0.0, walls) == pytest.approx(1.0, abs=1e-5)
    segment = np.array([[1.0, 2.0, 3.0, 2.0]], np.float32)
    assert ray((0.0, 2.0), 0.0, segment) == pytest.approx(1.0, abs=1e-5)
    assert ray((4.0, 2.0), np.pi, segment) == pytest.approx(1.0, abs=1e-5)
    assert ray((0.0, 2.0), np.pi, segment) == pytest.approx(sonar.MAX_RANGE)  # behind


def test_rays_through_corners_and_segment_ends():
    # Only the two walls meeting at (4, 4): a ray aimed exactly at the corner hits it.
    corner = np.array([[4.0, 0.0, 4.0, 4.0], [4.0, 4.0, 0.0, 4.0]], np.float32)
    assert ray((2.0, 2.0), np.pi / 4, corner) == pytest.approx(2 * np.sqrt(2), abs=1e-5)
    assert ray((1.0, 3.0), np.arctan2(1.0, 3.0), corner) == pytest.approx(np.sqrt(10), abs=1e-5)
    # The free end of a single wall counts; just past it the ray misses.
    post = np.array([[3.0, -1.0, 3.0, 1.0]], np.float32)
    assert ray((0.0, 1.0), 0.0, post) == pytest.approx(3.0, abs=1e-5)
    assert ray((0.0, -1.0), 0.0, post) == pytest.approx(3.0, abs=1e-5)
    assert ray((0.0, 1.01), 0.0, post) == pytest.approx(sonar.MAX_RANGE)


def test_zero_thickness_wall_is_never_missed():
    wall = np.array([[2.0, -1.0, 2.0, 1.0]], np.float32)
    angles = np.linspace(-np.arctan(0.5), np.arctan(0.5), 2001).astype(np.float32)
    origins = np.zeros((angles.size, 2), np.float32)
    got = np.asarray(rays(jnp.asarray(origins), jnp.asarray(angles), jnp.asarray(wall)))
    np.testing.assert_allclose(got, 2.0 / np.cos(angles.astype(np.float64)), rtol=1e-5)


def test_out_of_range_reads_max_range():
    far = box(-20, -20, 20, 20)
    np.testing.assert_array_equal(
        np.asarray(cast(jnp.array([0.0, 0.0, 0.3]), far)), sonar.MAX_RANGE
    )
    assert ray((0.0, 0.0), 0.0, box(1, 1, 2, 2)) == sonar.MAX_RANGE  # walls beside the ray
    got = np.asarray(cast(jnp.array([0.0, 0.0, 0.0]), far, 30.0))  # a longer range is honoured
    np.testing.assert_allclose(
        got, expected_box_ranges([0, 0, 0], (-20, -20, 20, 20), 30.0), atol=1e-4
    )


def test_cast_is_jittable_and_vmappable():
    poses = jnp.asarray(
        np.random.default_rng(0).uniform([1, 1, -3], [39, 17, 3], (32, 3)), jnp.float32
    )
    walls = jnp.asarray(WALLS)
    batch = np.asarray(jax.jit(jax.vmap(sonar.cast, in_axes=(0, None)))(poses, walls))
    single = np.stack([np.asarray(cast(p, walls)) for p in poses])
    np.testing.assert_allclose(np.asarray(sonar.cast(poses[0], walls)), single[0], atol=1e-5)
    np.testing.assert_allclose(batch, single, atol=1e-5)
    assert batch.shape == (32, 16) and batch.dtype == np.float32
    assert np.all((batch >= 0) & (batch <= sonar.MAX_RANGE))


def test_sense_is_noisy_cast_scaled_to_unit_range():
    pose, walls = jnp.array([2.0, 13.0, 0.4]), jnp.asarray(WALLS)
    keys = jax.random.split(jax.random.key(0), 4000)
    readings = np.asarray(jax.vmap(lambda k: sonar.sense(k, pose, walls, P))(keys))
    assert np.all((readings >= 0) & (readings <= 1))
    clean = np.asarray(sonar.cast(pose, walls)) / sonar.MAX_RANGE
    inside = clean < 0.9  # away from the clip at 1
    np.testing.assert_allclose(readings.mean(0)[inside], clean[inside], atol=2e-3)
    np.testing.assert_allclose(readings.std(0)[inside], P.range_noise / P.max_range, rtol=0.1)


# ------------------------------------------------------------------ map


def route_points(route: np.ndarray, spacing: float = 0.05) -> np.ndarray:
    """Points `[N, 2]` every `spacing` metres along the polyline."""
    pts = [route[:1]]
    for a, b in zip(route[:-1], route[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)) + 1)
        pts.append(a[None] + np.linspace(0, 1, n)[1:, None] * (b - a)[None])
    return np.concatenate(pts)


def np_wall_distance(points: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """`[N]` distance from each point to the nearest wall (NumPy, float64)."""
    p = points[:, None, :].astype(np.float64)
    a, b = walls[None, :, :2].astype(np.float64), walls[None, :, 2:].astype(np.float64)
    e = b - a
    u = np.clip(((p - a) * e).sum(-1) / (e * e).sum(-1), 0, 1)
    return np.linalg.norm(p - (a + u[..., None] * e), axis=-1).min(axis=1)


def test_map_extent_and_segments():
    assert WALLS.shape == (64, 4) and WALLS.dtype == np.float32
    xs, ys = WALLS[:, [0, 2]], WALLS[:, [1, 3]]
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (0.0, 40.0, 0.0, 18.0)
    lengths = np.hypot(WALLS[:, 2] - WALLS[:, 0], WALLS[:, 3] - WALLS[:, 1])
    assert lengths.min() > 0.5  # no degenerate pieces
    assert np.all((xs[:, 0] == xs[:, 1]) | (ys[:, 0] == ys[:, 1]))  # axis-aligned
    # Corridor A is 2.2 m wide: straight up and down from its centre line, 1.1 m each way.
    up = ray((30.7, 12.5), np.pi / 2, WALLS)  # between two north doors
    down = ray((33.7, 12.5), -np.pi / 2, WALLS)  # middle block, away from its door
    assert up == pytest.approx(1.1, abs=1e-4) and down == pytest.approx(1.1, abs=1e-4)
    # A 1.1 m doorway at x = 18: the sonar sees 5.5 m through it (out of range), but the
    # door posts are just beside it.
    assert ray((18.0, 12.5), np.pi / 2, WALLS) == sonar.MAX_RANGE
    assert ray((17.4, 12.5), np.pi / 2, WALLS) == pytest.approx(1.1, abs=1e-4)
    assert ray((18.6, 12.5), np.pi / 2, WALLS) == pytest.approx(1.1, abs=1e-4)


def test_the_distinct_floor_plan_widens_corridor_a_between_the_crossings():
    distinct = hospital.walls("distinct")
    # Corridor A is 3.4 m wide from the first cross corridor to the second, 2.2 m elsewhere.
    for x, down in ((20.7, 2.3), (6.7, 1.1), (31.0, 1.1)):
        assert ray((x, 12.5), -np.pi / 2, distinct) == pytest.approx(down, abs=1e-4), x
        assert ray((x, 12.5), np.pi / 2, distinct) == pytest.approx(1.1, abs=1e-4), x
    # Only the middle block between the crossings changes; the routes stay clear.
    changed = (distinct != WALLS).any(axis=1)
    xs = distinct[changed][:, [0, 2]]
    assert changed.sum() == 7 and np.all((xs >= 14.2) & (xs <= 28.0))
    for name, route in ROUTES.items():
        assert np_wall_distance(route_points(route), distinct).min() >= 0.5, name
    np.testing.assert_array_equal(hospital.walls("regular"), WALLS)
    with pytest.raises(ValueError, match="unknown floor plan 'round'"):
        hospital.walls("round")


def test_routes_are_clear_and_shaped_as_specified():
    assert set(ROUTES) == {"training", "overlapping", "different"}
    for name, route in ROUTES.items():
        assert route.dtype == np.float32 and route.ndim == 2 and route.shape[1] == 2
        assert np_wall_distance(route, WALLS).min() >= 0.5, name
        assert np_wall_distance(route_points(route), WALLS).min() >= 0.5, name
        np.testing.assert_array_equal(route[0], ROUTES["training"][0])  # same start
        pose = hospital.start_pose(route)
        heading = np.arctan2(*(route[1] - route[0])[::-1])
        np.testing.assert_allclose(pose, [*route[0], heading], atol=1e-6)
    train = ROUTES["training"]
    assert 19.0 <= hospital.route_length(train) <= 22.0
    assert train[0, 0] < 10 and train[0, 1] > 9  # upper-left
    turns = np.diff(np.arctan2(*np.diff(train, axis=0).T[::-1]))
    assert np.sum(np.abs(turns) > 1.0) >= 1  # at least one corner
    # Overlapping: same first segment direction, shares the training route up to its first
    # corner and is then more than 1 m away from it; different: away after 1 m.
    on_train = route_points(train)
    for name, shared_m in (("overlapping", 11.6), ("different", 0.0)):
        pts = route_points(ROUTES[name])
        along = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        dist = np.linalg.norm(pts[:, None] - on_train[None], axis=-1).min(axis=1)
        assert np.all(dist[along <= shared_m] < 1e-4), name
        assert np.all(dist[along > shared_m + 1.5] > 1.0), name


# ------------------------------------------------------------------ dynamics


def drive(key, pose, commands, walls, params):
    """Random drive: `lax.scan` of `sonar.step` over `commands` `[T]` -> per-step arrays."""
    _, state = sonar.reset(key, pose, walls, params)

    def body(state, inputs):
        key, command = inputs
        obs, new, collided, _ = sonar.step(key, state, command, walls, params)
        motor = sonar.motor_vector(state.velocity, command, params)
        return new, (obs, new.pose, new.velocity, collided, motor)

    keys = jax.random.split(key, commands.shape[0])
    return jax.lax.scan(body, state, (keys, commands))[1]


drive_batch = jax.jit(jax.vmap(drive, in_axes=(0, 0, 0, None, None)))


def biased_commands(rng, batch, steps):
    """Random commands, mostly forward-going so robots reach the walls."""
    probs = np.array([0.05, 0.45, 0.1, 0.1, 0.15, 0.15])
    return jnp.asarray(rng.choice(6, size=(batch, steps), p=probs), jnp.int32)


def test_random_drives_never_end_inside_a_wall():
    rng = np.random.default_rng(1)
    batch, steps = 64, 400
    starts = np.concatenate([route_points(r, 0.5) for r in ROUTES.values()])
    starts = starts[rng.choice(len(starts), batch)]
    poses = np.concatenate([starts, rng.uniform(-np.pi, np.pi, (batch, 1))], 1)
    keys = jax.random.split(jax.random.key(1), batch)
    walls = jnp.asarray(WALLS)
    obs, pose, vel, collided, motor = drive_batch(
        keys, jnp.asarray(poses, jnp.float32), biased_commands(rng, batch, steps), walls, P
    )
    pose, collided, vel = np.asarray(pose), np.asarray(collided), np.asarray(vel)
    clearance = np_wall_distance(pose[..., :2].reshape(-1, 2), WALLS)
    assert clearance.min() >= P.radius - 1e-4
    assert collided.sum() > 20  # the walls were really reached
    # A collision leaves the pose as it was and stops the robot.
    prev = np.concatenate([poses[:, None].astype(np.float32), pose[:, :-1]], axis=1)
    np.testing.assert_array_equal(pose[collided], prev[collided])
    assert np.all(vel[collided] == 0)
    obs, motor = np.asarray(obs), np.asarray(motor)
    assert np.all((obs >= 0) & (obs <= 1)) and np.all((motor >= 0) & (motor <= 1))
    assert np.all(motor[..., 2:].sum(-1) == 1)


def test_fast_robot_does_not_tunnel_through_a_thin_wall():
    # 20 m/s reaches 2 m per step: the end point would be clear beyond the wall, but the
    # swept circle touches it, so the robot stops before.
    params = P.replace(forward_speed=20.0, max_accel=1000.0, velocity_noise=0.0)
    wall = jnp.array([[1.0, -1.0, 1.0, 1.0]], jnp.float32)
    _, state = sonar.reset(jax.random.key(0), jnp.array([0.0, 0.0, 0.0]), wall, params)
    _, state, collided, _ = sonar.step(jax.random.key(1), state, sonar.FORWARD, wall, params)
    assert bool(collided) and float(state.pose[0]) == 0.0
    assert np.all(np.asarray(state.velocity) == 0)


def test_velocities_respect_acceleration_limits():
    params = P.replace(velocity_noise=0.0, angular_velocity_noise=0.0)
    rng = np.random.default_rng(2)
    batch, steps = 16, 200
    poses = jnp.asarray(np.tile([[20.0, 9.0, 0.0]], (batch, 1)), jnp.float32)
    open_room = jnp.asarray(box(-50, -50, 90, 70))  # nothing to hit
    commands = jnp.asarray(rng.integers(0, 6, (batch, steps)), jnp.int32)
    *_, vel, collided, _ = drive_batch(
        jax.random.split(jax.random.key(2), batch), poses, commands, open_room, params
    )
    assert not np.asarray(collided).any()
    vel = np.concatenate([np.zeros((batch, 1, 2)), np.asarray(vel)], axis=1)
    dv = np.abs(np.diff(vel, axis=1))
    assert dv[..., 0].max() <= P.max_accel * P.dt + 1e-6
    assert dv[..., 1].max() <= P.max_angular_accel * P.dt + 1e-6
    assert dv[..., 0].max() >= P.max_accel * P.dt - 1e-6  # the limit is reached
    # Every velocity is between the previous one and the commanded target.
    targets = np.asarray(sonar.command_targets(params))[np.asarray(commands)]
    lo, hi = np.minimum(vel[:, :-1], targets), np.maximum(vel[:, :-1], targets)
    assert np.all((vel[:, 1:] >= lo - 1e-6) & (vel[:, 1:] <= hi + 1e-6))
    # Held long enough, each command reaches its target exactly.
    held = jnp.repeat(jnp.arange(6, dtype=jnp.int32)[:, None], 40, axis=1)
    *_, v_held, _, _ = drive_batch(
        jax.random.split(jax.random.key(3), 6), poses[:6], held, open_room, params
    )
    np.testing.assert_allclose(
        np.asarray(v_held)[:, -1], np.asarray(sonar.command_targets(params)), atol=1e-6
    )


def test_motion_follows_the_unicycle_model():
    params = P.replace(velocity_noise=0.0, angular_velocity_noise=0.0)
    room = jnp.asarray(box(-50, -50, 50, 50))
    state = sonar.SonarState(pose=jnp.array([0.0, 0.0, 0.3]), velocity=jnp.array([0.5, 0.5]))
    _, new, collided, _ = sonar.step(jax.random.key(0), state, sonar.FORWARD_LEFT, room, params)
    mid = 0.3 + 0.5 * 0.5 * 0.1
    np.testing.assert_allclose(
        np.asarray(new.pose), [0.05 * np.cos(mid), 0.05 * np.sin(mid), 0.35], atol=1e-6
    )
    assert not bool(collided)


def test_motor_vector_mapping():
    cases = [
        ((0.0, 0.0), sonar.STOP, [0.0, 0.5]),
        ((0.5, 0.0), sonar.FORWARD, [1.0, 0.5]),
        ((0.25, -0.5), sonar.FORWARD_RIGHT, [0.5, 0.0]),
        ((0.0, 0.5), sonar.TURN_LEFT, [0.0, 1.0]),
        ((-0.01, 0.7), sonar.TURN_LEFT, [0.0, 1.0]),
    ]  # noise beyond the range clips
    for velocity, command, scaled in cases:
        m = np.asarray(sonar.motor_vector(jnp.array(velocity), command, P))
        assert m.shape == (8,)
        np.testing.assert_allclose(m[:2], scaled, atol=1e-6)
        np.testing.assert_array_equal(m[2:], np.eye(6)[command])


def test_teacher_command_choice():
    pose = jnp.array([0.0, 0.0, 0.0])
    expected = {
        (1.0, 0.0): sonar.FORWARD,
        (1.0, 0.2): sonar.FORWARD_LEFT,
        (1.0, -0.2): sonar.FORWARD_RIGHT,
        (0.0, 1.0): sonar.TURN_LEFT,
        (0.0, -1.0): sonar.TURN_RIGHT,
        (-1.0, 0.01): sonar.TURN_LEFT,
    }
    for target, command in expected.items():
        assert int(sonar.teacher_command(pose, jnp.array(target), P)) == command, target


# ------------------------------------------------------------------ teacher logs


@pytest.fixture(scope="module")
def teacher_logs():
    keys = jax.random.split(jax.random.key(7), 8)
    walls = jnp.asarray(WALLS)
    return {
        name: jax.tree.map(
            np.asarray,
            jax.vmap(lambda k, r=route: sonar.teacher_log(k, jnp.asarray(r), walls, P))(keys),
        )
        for name, route in ROUTES.items()
    }


def test_teacher_completes_every_route(teacher_logs):
    for name, (readings, motor, poses, collisions, length) in teacher_logs.items():
        route = ROUTES[name]
        assert not collisions.any(), name
        # 0.5 m/s over the route, plus turning and accelerating: a plausible duration.
        nominal = hospital.route_length(route) / (P.forward_speed * P.dt)
        assert np.all(length >= nominal) and np.all(length <= 1.3 * nominal), (name, length)
        for log in range(len(length)):
            n = length[log]
            end = poses[log, n - 1, :2]
            assert np.linalg.norm(end - route[-1]) < 0.5, name
            assert np_wall_distance(poses[log, :n, :2], WALLS).min() >= P.radius + 0.1, name
            np.testing.assert_allclose(poses[log, 0], hospital.start_pose(route), atol=1e-6)
            commands = motor[log, :n, 2:].argmax(1)
            assert commands[-1] == sonar.STOP and np.all(commands[:-1] != sonar.STOP), name
            assert np.all(readings[log, n:] == 0) and np.all(motor[log, n:] == 0)
            assert np.all(poses[log, n:] == 0)
            assert np.all((readings[log, :n] >= 0) & (readings[log, :n] <= 1))
            assert np.all((motor[log, :n] >= 0) & (motor[log, :n] <= 1))
    train_len = teacher_logs["training"][4]
    assert np.all((train_len >= 400) & (train_len <= 550))


def test_teacher_log_rows_match_dynamics(teacher_logs):
    # Row t + 1's measured velocity is at most one acceleration step plus noise from row t.
    _, motor, poses, _, length = teacher_logs["training"]
    n = length[0]
    v = motor[0, :n, 0] * P.forward_speed
    assert np.abs(np.diff(v)).max() <= P.max_accel * P.dt + 6 * P.velocity_noise
    step = np.linalg.norm(np.diff(poses[0, :n, :2], axis=0), axis=1)
    assert step.max() <= (P.forward_speed + 6 * P.velocity_noise) * P.dt


def test_gymnax_style_reset_and_step():
    walls = jnp.asarray(WALLS)
    pose = jnp.asarray(hospital.start_pose(ROUTES["training"]))
    obs, state = sonar.reset(jax.random.key(0), pose, walls, P)
    assert obs.shape == (16,) and state.velocity.shape == (2,)
    obs, state, collided, info = jax.jit(sonar.step)(
        jax.random.key(1), state, jnp.int32(sonar.FORWARD), walls, P
    )
    assert obs.shape == (16,) and state.pose.shape == (3,) and collided.dtype == jnp.bool_
    assert state.pose.dtype == jnp.float32 and info == {}


def test_map_figure_is_written_by_a_module_that_needs_no_jax(tmp_path, teacher_logs):
    trajectories = {
        name: [log[:n, :2] for log, n in zip(logs[2][:2], logs[4][:2])]
        for name, logs in teacher_logs.items()
    }
    path = plot_hospital_map(
        WALLS,
        ROUTES,
        trajectories,
        tmp_path / "sub" / "map.png",
        collisions={"training": np.array([[5.0, 12.5]])},
    )
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    code = "import sys, jaxloc.plots.hospital; sys.exit('jax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
