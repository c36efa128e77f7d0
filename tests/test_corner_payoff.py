"""`python -m jaxloc.corner_payoff`: its turn drive is predictive control, its straight
drive parts from it at the switch and only there, its agent drive is the Q network's
greedy policy, its sums match hand-written loops, and the command reads a finished
sonar Q-learning run, writes its results and refuses bad input."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sweep_helpers import run_tiny

from jaxloc import corner_payoff
from jaxloc.algorithms import rl
from jaxloc.envs import hospital, sonar
from jaxloc.models import autoencoder, elman
from jaxloc.tasks import sonar_route
from jaxloc.tasks.anticipation import Thresholds
from jaxloc.tasks.sonar_follow import SonarFollow, route_marks

STEPS = 40
NEVER_ENDS = Thresholds(good_below=0.03, end_above=1e9, middle=0.1, end_reward=0.0)


def task(robot, start):
    key = jax.random.key(3)
    coder = autoencoder.init_params(jax.random.fold_in(key, 0), sonar.N_SONARS, 8)
    net = elman.init_params(jax.random.fold_in(key, 1), 8 + sonar.N_MOTOR, 5, 4)
    params = SonarFollow.params_for(
        hospital.walls(),
        start,
        coder,
        net,
        route_marks(hospital.routes()["training"]),
        thresholds=NEVER_ENDS,
        robot=robot,
        max_steps_in_episode=STEPS,
    )
    return coder, net, params


# 1.5 m before the first corner's waypoint, heading along the first leg.
NEAR_CORNER = np.array([11.6, 12.5, 0.0], np.float32)


def test_the_turn_drive_is_predictive_control():
    robot = sonar.SonarParams(velocity_noise=0.0, angular_velocity_noise=0.0, range_noise=0.0)
    coder, net, params = task(robot, NEAR_CORNER)
    key = jax.random.key(0)
    out = corner_payoff.drive(key, NEAR_CORNER, "turn", net, params, sonar.FORWARD, 4, 1.0)

    def encoder(readings):
        return autoencoder.encode(coder, readings)

    make_policy = sonar_route.predictive(net, encoder, 4, sonar.FORWARD)
    goal = jnp.asarray(hospital.routes()["training"][-1])
    poses, _, _ = sonar_route.drive(
        key, NEAR_CORNER, params.walls, robot, make_policy, goal, 0.1, STEPS
    )
    # `drive` gives the position before each step, `sonar_route.drive` the pose after it.
    np.testing.assert_allclose(out["position"][1:], poses[:-1, :2], atol=1e-5)


def test_the_straight_drive_parts_at_the_switch_and_drives_forward():
    start = np.array([12.0, 12.5, 0.0], np.float32)  # 1.1 m before the corner's waypoint
    _, net, params = task(sonar.SonarParams(), start)
    # A network that always predicts FORWARD RIGHT: its drive arcs past the waypoint.
    n_in, _, horizon = elman.shapes(net)
    turning = np.arange(horizon) * n_in + n_in - sonar.N_COMMANDS + sonar.FORWARD_RIGHT
    net = {**net, "b_out": net["b_out"].at[turning].set(5.0)}
    key = jax.random.key(1)
    turn, straight = (
        corner_payoff.drive(key, start, mode, net, params, sonar.FORWARD_RIGHT, 4, 1.0)
        for mode in ("turn", "straight")
    )
    assert np.all(np.asarray(turn["command"]) == sonar.FORWARD_RIGHT)
    corner = hospital.routes()["training"][1]
    near = np.linalg.norm(np.asarray(turn["position"]) - corner, axis=1) < 1.0
    switch = int(turn["switch"])
    assert 0 < switch < STEPS and switch == int(np.argmax(near))
    assert int(straight["switch"]) == switch
    for k in ("position", "command", "reward", "error"):
        np.testing.assert_array_equal(turn[k][:switch], straight[k][:switch])
    assert np.all(np.asarray(straight["command"][switch:]) == sonar.FORWARD)
    assert np.all(turn["alive"]) and np.all(straight["alive"])


def test_the_agent_drive_is_greedy_and_an_error_ends_it():
    _, net, params = task(sonar.SonarParams(), NEAR_CORNER)
    q = rl.init_q(jax.random.key(2), 8 + sonar.N_MOTOR + 5, 7, sonar.N_COMMANDS)
    out = corner_payoff.drive(
        jax.random.key(4), NEAR_CORNER, "agent", net, params, sonar.FORWARD, 4, 1.0, q
    )
    greedy = jax.vmap(lambda s: jnp.argmax(rl.q_values(q, s)))(out["obs"])
    np.testing.assert_array_equal(out["command"], greedy)
    # The same drive with an end threshold below its errors stops at the first such step.
    errors = np.asarray(out["error"])
    end_above = float(np.median(errors[1:]))
    ending = params.replace(thresholds=NEVER_ENDS.replace(end_above=end_above))
    ended = corner_payoff.drive(
        jax.random.key(4), NEAR_CORNER, "agent", net, ending, sonar.FORWARD, 4, 1.0, q
    )
    last = int(np.argmax(errors > end_above))
    alive = np.asarray(ended["alive"])
    assert alive[: last + 1].all() and not alive[last + 1 :].any()
    assert np.all(np.asarray(ended["reward"])[last + 1 :] == 0.0)
    with pytest.raises(ValueError, match="mode must be one of"):
        corner_payoff.drive(jax.random.key(4), NEAR_CORNER, "replay", net, params, 1, 4, 1.0)


def test_returns_and_window_means_match_loops():
    rng = np.random.default_rng(0)
    rewards = rng.uniform(size=(4, 12))
    start = np.array([0, 5, 11, 12])
    discount = 0.9
    to_go = corner_payoff.returns_to_go(rewards, discount)
    from_start = corner_payoff.discounted_from(rewards, start, discount)
    means = corner_payoff.window_mean(rewards, start, 3)
    for i in range(4):
        for t in range(12):
            expected = sum(discount ** (k - t) * rewards[i, k] for k in range(t, 12))
            assert to_go[i, t] == pytest.approx(expected)
        s = start[i]
        assert from_start[i] == pytest.approx(to_go[i, s] if s < 12 else 0.0)
        assert means[i] == pytest.approx(rewards[i, s : s + 3].sum() / 3)


@pytest.fixture(scope="module")
def agents_run(tiny_sonar_run, tmp_path_factory):
    return run_tiny(
        "sonar_rl",
        f"""
[source]
results = "{tiny_sonar_run}"
[schedule]
episodes = 40
epoch = 20
chunk_episodes = 20
max_steps = 50
""",
        tmp_path_factory.mktemp("sonar_rl"),
    )


def test_the_command_reads_a_q_learning_run_and_refuses_bad_input(agents_run, tmp_path, capsys):
    out = tmp_path / "payoff"
    argv = ["--agents", str(agents_run), "--out", str(out)]
    assert corner_payoff.main(argv) == 0
    payoff = json.loads((out / "payoff.json").read_text())
    assert payoff["discount"] == 0.96 and payoff["radius"] == corner_payoff.RADIUS
    rows = payoff["networks"]
    assert [r["seed"] for r in rows] == [0, 1] and all(r["starts"] == 3 for r in rows)
    assert all(0 <= r["reached_switch"] <= 3 for r in rows)
    with np.load(out / "steps.npz") as f:
        assert f["turn_reward"].shape == (2, 3, 60)  # networks, starts, the run's max_steps
        assert f["agent_value"].shape == f["turn_agent_command"].shape == (2, 3, 60)
        assert not any(k.startswith("q_") for k in f.files)
    assert (out / "payoff.md").is_file() and (out / "figures" / "payoff.png").is_file()
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["command"].startswith("python -m jaxloc.corner_payoff --agents")

    capsys.readouterr()
    assert corner_payoff.main(argv) == 2
    assert "use --force" in capsys.readouterr().err
    assert corner_payoff.main([*argv, "--force", "--radius", "0"]) == 2
    assert "--radius must be > 0" in capsys.readouterr().err
    assert corner_payoff.main(["--agents", str(tmp_path / "none"), "--out", str(out)]) == 2
    assert "no sonar_rl run" in capsys.readouterr().err
