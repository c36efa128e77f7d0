"""Q-learning from prediction error: known optimal Q, reward and exploration schedules,
an episode with a known outcome, loading the grid-world checkpoints, the CLI."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import sweep
from jaxloc.algorithms import rl
from jaxloc.envs import grid_world as gw
from jaxloc.experiments import grid_world, grid_world_rl
from jaxloc.models import elman
from jaxloc.runtime.program import Program
from jaxloc.tasks import grid_path

# A two-state MDP with a closed-form optimal Q (discount 0.9):
# state 0: action 0 stays (reward 1), action 1 goes to state 1 (reward 0);
# state 1: action 0 goes to state 0 (reward 0), action 1 stays (reward 0.5).
# V(0) = 1 / (1 - 0.9) = 10; V(1) = max(0.5 / 0.1, 0.9 * 10) = 9.
NEXT = np.array([[0, 1], [0, 1]])
REWARD = np.array([[1.0, 0.0], [0.0, 0.5]], np.float32)
Q_STAR = np.array([[10.0, 0.9 * 9.0], [0.9 * 10.0, 0.5 + 0.9 * 9.0]])


def test_q_learning_converges_to_the_closed_form_optimum():
    states = jnp.eye(2)

    @jax.jit
    def learn(key):
        q = rl.init_q(jax.random.key(0), 2, 30, 2)

        def step(carry, key):
            q, velocity = carry
            k_s, k_a = jax.random.split(key)
            s = jax.random.randint(k_s, (), 0, 2)  # uniform exploration (off-policy)
            a = jax.random.randint(k_a, (), 0, 2)
            s_next = jnp.asarray(NEXT)[s, a]
            target = rl.td_target(
                jnp.asarray(REWARD)[s, a], rl.q_values(q, states[s_next]), 0.9, jnp.bool_(False)
            )
            return rl.q_update(q, velocity, states[s], a, target, 0.02, 0.5), None

        (q, _), _ = jax.lax.scan(
            step, (q, jax.tree.map(jnp.zeros_like, q)), jax.random.split(key, 60_000)
        )
        return jax.vmap(lambda s: rl.q_values(q, s))(states)

    np.testing.assert_allclose(learn(jax.random.key(1)), Q_STAR, atol=0.15)


def test_terminal_targets_do_not_bootstrap():
    assert rl.td_target(1.0, jnp.array([5.0, 7.0]), 0.9, jnp.bool_(True)) == 1.0
    np.testing.assert_allclose(
        rl.td_target(1.0, jnp.array([5.0, 7.0]), 0.9, jnp.bool_(False)), 1.0 + 0.9 * 7.0
    )


def test_reward_of_a_hand_made_error_trace():
    errors = jnp.array([0.0, 0.049, 0.05, 0.12, 0.2, 0.2001, 0.9])
    reward, ends = rl.prediction_reward(errors, rl.Agent())
    np.testing.assert_array_equal(reward, [1, 1, 0, 0, 0, -1, -1])
    np.testing.assert_array_equal(ends, [0, 0, 0, 0, 0, 1, 1])
    sonar_like = rl.Agent(good_below=0.03, end_above=0.1875, good=1.0, middle=0.1, end_reward=0.0)
    reward, ends = rl.prediction_reward(jnp.array([0.01, 0.05, 0.3]), sonar_like)
    np.testing.assert_allclose(reward, [1.0, 0.1, 0.0])
    np.testing.assert_array_equal(ends, [0, 0, 1])


def test_exploration_rises_log_linearly_to_the_best_distance():
    agent = rl.Agent()
    steps = jnp.arange(0, 61)
    eps = rl.epsilon(steps, 40, agent)
    np.testing.assert_allclose(eps[0], 1e-4, rtol=1e-5)
    np.testing.assert_allclose(eps[20], np.sqrt(1e-4 * 0.2), rtol=1e-4)  # halfway: geometric
    np.testing.assert_allclose(eps[40:], 0.2, rtol=1e-5)
    assert np.all(np.diff(np.asarray(eps)) >= 0)


def test_an_episode_with_a_known_outcome():
    """A Q function that always picks RIGHT, certain moves and an error limit that never
    ends the episode: the robot runs the original path's first straight (29 cells), one
    cell past it, and stops at the grid's edge."""
    gp = gw.GridWorldParams(move_prob=1.0, sensor_noise=0.0)
    world = gw.make_world(jax.random.key(0), gp)
    path = gw.make_paths(gp)["original"]
    net = elman.init_params(jax.random.key(1), gw.N_IN, 5, 2)
    q = rl.init_q(jax.random.key(2), gw.N_IN + 5, 4, gw.N_ACTIONS)
    q = {**jax.tree.map(jnp.zeros_like, q), "b2": jnp.array([0.0, 0.0, 0.0, 1.0])}
    agent = rl.Agent(end_above=1e9)

    def run(max_steps, gp=gp):
        _, _, stats = grid_path.q_episode(
            jax.random.key(3),
            q,
            jax.tree.map(jnp.zeros_like, q),
            net,
            world,
            path,
            gp,
            agent,
            best=0,
            explore=False,
            learn=False,
            max_steps=max_steps,
        )
        return {k: int(v) for k, v in stats.items()}

    # The band rule counts the path index beside the robot: one ahead along the straight,
    # and at the cell past the corner, the first cell of the next leg (diagonally beside).
    assert run(20) == {"distance": 21, "completed": 0, "moved": 20, "steps": 20}
    assert run(40) == {"distance": 30, "completed": 0, "moved": 30, "steps": 40}
    on_path = dataclasses.replace(gp, progress="on_path")  # only the cells stood on
    assert run(20, on_path) == {"distance": 20, "completed": 0, "moved": 20, "steps": 20}
    assert run(40, on_path) == {"distance": 29, "completed": 0, "moved": 30, "steps": 40}


ZERO_Q = rl.init_q(jax.random.key(2), gw.N_IN + 5, 4, gw.N_ACTIONS)


def zero_network_episode(explore, end_on_error=True):
    """An episode of the zero network in the default world: every prediction is
    sigmoid(0) = 0.5, so the command part alone errs by 4 * 0.25 / 2 > 0.2 from step 2."""
    gp = gw.GridWorldParams()
    zero_net = jax.tree.map(jnp.zeros_like, elman.init_params(jax.random.key(1), gw.N_IN, 5, 2))
    return grid_path.q_episode(
        jax.random.key(3),
        ZERO_Q,
        jax.tree.map(jnp.zeros_like, ZERO_Q),
        zero_net,
        gw.make_world(jax.random.key(0), gp),
        gw.make_paths(gp)["original"],
        gp,
        rl.Agent(),
        best=0,
        explore=explore,
        learn=True,
        max_steps=50,
        end_on_error=end_on_error,
    )


def test_a_large_error_ends_the_episode_at_once():
    _, _, stats = zero_network_episode(explore=True)
    assert int(stats["steps"]) == 2


def test_a_greedy_episode_goes_on_past_the_error_limit_and_learns_what_the_ended_one_does():
    """The thesis' evaluation: the error limit does not end the episode. With the zero
    network the error crosses it at step 2 (as above); without `end_on_error` the robot
    drives on to the step limit, and the Q updates are those of the episode that ended."""
    q = ZERO_Q

    def run(end_on_error):
        return zero_network_episode(explore=False, end_on_error=end_on_error)

    q_ended, v_ended, ended = run(True)
    q_on, v_on, went_on = run(False)
    assert int(ended["steps"]) == 2 and int(went_on["steps"]) == 50
    for a, b in zip(jax.tree.leaves((q_ended, v_ended)), jax.tree.leaves((q_on, v_on))):
        np.testing.assert_array_equal(a, b)
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(q), jax.tree.leaves(q_on)))


def test_an_error_on_the_last_allowed_step_counts_as_ending_the_episode():
    """With the zero network the error first exceeds the limit at step 2 (as above): an
    episode allowed 2 steps ends by error, one allowed 1 step or with no limit does not."""
    zero_net = jax.tree.map(jnp.zeros_like, elman.init_params(jax.random.key(1), gw.N_IN, 5, 2))
    q = rl.init_q(jax.random.key(2), gw.N_IN + 5, 4, gw.N_ACTIONS)
    env, params, state = grid_path.environment(
        jnp.zeros((4, 4, 3)), jnp.zeros(2), gw.GridWorldParams()
    )
    task = rl.Task(env=env, params=params, sensor=lambda obs: 0 * obs, track=lambda s, *_: s)

    def run(agent, max_steps):
        *_, steps, ended = rl.q_episode(
            jax.random.key(3),
            q,
            jax.tree.map(jnp.zeros_like, q),
            zero_net,
            agent,
            task,
            state,
            {},
            lambda t: 0.0,
            False,
            max_steps,
        )
        return int(steps), bool(ended)

    assert run(rl.Agent(), 2) == (2, True)
    assert run(rl.Agent(), 1) == (1, False)
    assert run(rl.Agent(end_above=1e9), 2) == (2, False)


def test_an_episode_with_replay_stores_the_steps_it_learns_from():
    """The zero network's episode of 2 steps (above): learning, it stores both steps'
    transitions and moves Q away from the episode without replay; not learning, it
    changes neither the buffer nor Q."""
    zero_net = jax.tree.map(jnp.zeros_like, elman.init_params(jax.random.key(1), gw.N_IN, 5, 2))
    q = rl.init_q(jax.random.key(2), gw.N_IN + 5, 4, gw.N_ACTIONS)
    env, params, state = grid_path.environment(
        jnp.zeros((4, 4, 3)), jnp.zeros(2), gw.GridWorldParams()
    )
    task = rl.Task(env=env, params=params, sensor=lambda obs: 0 * obs, track=lambda s, *_: s)
    empty = rl.Replay.empty(8, gw.N_IN + 5)

    def run(learn, replay):
        return rl.q_episode(
            jax.random.key(3),
            q,
            jax.tree.map(jnp.zeros_like, q),
            zero_net,
            rl.Agent(),
            task,
            state,
            {},
            lambda t: 0.0,
            learn,
            50,
            replay=replay,
            replay_batch=4 if replay is not None else 0,
        )

    q_plain, *_ = run(True, None)
    q_replayed, _, _, steps, ended, stored = run(True, empty)
    assert (int(steps), bool(ended)) == (2, True)
    assert int(stored.added) == 2
    assert list(np.asarray(stored.terminals[:3])) == [False, True, False]
    np.testing.assert_array_equal(stored.next_states[0], stored.states[1])
    assert any(not np.allclose(q_plain[k], q_replayed[k]) for k in q)
    q_still, _, _, _, _, untouched = run(False, empty)
    assert int(untouched.added) == 0
    np.testing.assert_array_equal(untouched.states, empty.states)
    for k in q:
        np.testing.assert_array_equal(q_still[k], q[k])
    with pytest.raises(ValueError, match="replay_batch must be >= 1"):
        rl.q_episode(
            jax.random.key(3),
            q,
            q,
            zero_net,
            rl.Agent(),
            task,
            state,
            {},
            lambda t: 0.0,
            True,
            50,
            replay=empty,
        )


# --- the grid_world_rl sweep on the networks of a tiny grid-world run ---------------------


def tiny_rl_file(source, tmp_path, extra=""):
    text = f"""
[source]
results = "{source}"
horizons = [3]
[schedule]
training_episodes = 40
greedy_episodes = 20
epoch = 20
chunk_episodes = 20
max_steps = 30
{extra}"""
    path = tmp_path / "rl.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def source_run(tiny_grid_run):
    return tiny_grid_run


def test_checkpoint_loading_round_trip(source_run):
    """The loaded networks reproduce the run's own last evaluation of the test error."""
    cfg, groups = grid_world.trained_networks(source_run)
    data = grid_world.make_data(cfg)
    saved = np.load(source_run / "metrics.npz")
    test = list(saved["metric_names"]).index("test")
    assert sum(len(g["seed"]) for g in groups) == len(saved["seed"])
    for g in groups:
        for i, (cid, seed) in enumerate(zip(g["config_id"], g["seed"])):
            params = {k: jnp.asarray(v[i]) for k, v in g["params"].items()}
            error = grid_world.mean_offline_error(
                params, data["test_x"][seed], data["test_len"][seed]
            )
            row = np.flatnonzero((saved["config_id"] == cid) & (saved["seed"] == seed))[0]
            np.testing.assert_allclose(error, saved["metrics"][row, -1, test], rtol=1e-5)


def test_rl_sweep_runs_and_does_not_depend_on_the_strategy(source_run, tmp_path, capsys):
    shutil.copytree(source_run.parent, tmp_path / "grid")  # its sweep file and run
    source_run = tmp_path / "grid" / "run"  # a copy: this test resumes it
    cfg_path = tiny_rl_file(source_run, tmp_path)
    out = tmp_path / "rl"
    assert (
        sweep.main(["grid_world_rl", "--config", str(cfg_path), "--out", str(out), "--no-figures"])
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["unit"] == "episode" and summary["passes"] == 60
    assert [c["horizon"] for c in summary["configurations"]] == [3] * 2
    saved = np.load(out / "metrics.npz")
    assert saved["metrics"].shape == (4, 3, len(grid_world_rl.METRICS))
    # The record names the grid-world run the networks came from ...
    provenance = json.loads((out / "provenance.json").read_text())
    source = json.loads((source_run / "provenance.json").read_text())
    assert provenance["source"] == {
        "folder": str(source_run.resolve()),
        "git_commit": source["git_commit"],
        "finished": source["finished"],
    }
    # ... a resume goes on after the source was only resumed (its networks unchanged) ...
    resume = ["--config", str(cfg_path), "--out", str(out), "--resume", "--no-figures"]
    assert (
        sweep.main(
            [
                "grid_world",
                "--config",
                str(tmp_path / "grid" / "sweep.toml"),
                "--out",
                str(source_run),
                "--resume",
                "--no-figures",
            ]
        )
        == 0
    )
    assert sweep.main(["grid_world_rl", *resume]) == 0
    # ... and refuses to go on from another run.
    provenance = json.loads((out / "provenance.json").read_text())
    provenance["source"]["finished"] = "2000-01-01T00:00:00+00:00"
    (out / "provenance.json").write_text(json.dumps(provenance))
    assert sweep.main(["grid_world_rl", *resume]) == 2
    assert "no longer holds the run this run started from" in capsys.readouterr().err

    from jaxloc.runtime import config

    plan = grid_world_rl.make_plan(config.load(cfg_path, grid_world_rl.Config))
    for strategy in ("vmap", "map"):
        program = Program(grid_world_rl, plan, [strategy] * len(plan.groups))
        states, chunks = program.init(), []
        for chunk in range(3):
            states, values = program.chunk(states, chunk * program.evals_per_chunk)
            chunks.append(np.concatenate(values))
        np.testing.assert_allclose(
            np.concatenate(chunks, axis=1), saved["metrics"], rtol=1e-6, atol=1e-6
        )


def test_missing_grid_world_results_name_the_command(tmp_path, capsys):
    cfg_path = tiny_rl_file(tmp_path / "nothing", tmp_path)
    out = tmp_path / "rl"
    assert sweep.main(["grid_world_rl", "--config", str(cfg_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "python -m jaxloc.sweep grid_world" in err, err
    assert not out.exists()


def test_the_source_run_is_never_the_output(source_run, tmp_path, capsys):
    cfg_path = tiny_rl_file(source_run, tmp_path)
    before = {p: p.read_bytes() for p in source_run.glob("*") if p.is_file()}
    assert (
        sweep.main(
            ["grid_world_rl", "--config", str(cfg_path), "--out", str(source_run), "--force"]
        )
        == 2
    )
    assert "is the run this sweep reads" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in source_run.glob("*") if p.is_file()} == before


def test_another_sweeps_run_as_source_is_named_and_not_offered_for_replacing(tmp_path, capsys):
    from jaxloc.experiments import alternating
    from jaxloc.runtime import config

    other = tmp_path / "alternating_run"
    other.mkdir()
    cfg = config.load(sweep.SWEEPS / "alternating.toml", alternating.Config)
    (other / "config.json").write_text(json.dumps(config.to_dict(cfg)))
    (other / "metrics.npz").write_bytes(b"")
    cfg_path = tiny_rl_file(other, tmp_path)
    assert (
        sweep.main(["grid_world_rl", "--config", str(cfg_path), "--out", str(tmp_path / "rl")]) == 2
    )
    err = capsys.readouterr().err
    assert "holds a run that is not a grid_world run" in err and "--force" not in err, err


def test_a_horizon_the_source_lacks_is_refused(source_run, tmp_path, capsys):
    cfg_path = tiny_rl_file(source_run, tmp_path)
    cfg_path.write_text(cfg_path.read_text().replace("horizons = [3]", "horizons = [10]"))
    assert (
        sweep.main(["grid_world_rl", "--config", str(cfg_path), "--out", str(tmp_path / "rl")]) == 2
    )
    assert "source.horizons [10] are not in the grid-world run" in capsys.readouterr().err


@pytest.mark.parametrize("collision_ends", [False, True])
def test_a_collision_ends_the_sonar_episode_only_when_asked(collision_ends):
    """A Q function that always drives FORWARD at a wall 1 m ahead, and an error limit that
    never ends the episode: the robot reaches the wall and stays against it to the step
    limit, or the episode ends at its first collision."""
    from jaxloc.envs import sonar
    from jaxloc.tasks import sonar_route

    sp = sonar.SonarParams()
    walls = jnp.array([[1.0, -5.0, 1.0, 5.0]])
    net = elman.init_params(jax.random.key(1), 4 + sonar.N_MOTOR, 5, 2)
    q = rl.init_q(jax.random.key(2), 4 + sonar.N_MOTOR + 5, 4, sonar.N_COMMANDS)
    bias = jnp.zeros(sonar.N_COMMANDS).at[sonar.FORWARD].set(1.0)
    q = {**jax.tree.map(jnp.zeros_like, q), "b2": bias}
    _, _, stats, steps, ended = sonar_route.q_episode(
        jax.random.key(3),
        q,
        jax.tree.map(jnp.zeros_like, q),
        net,
        rl.Agent(end_above=1e9),
        walls,
        sp,
        lambda readings: readings[:4],
        jnp.zeros(3),
        jnp.array([-5.0, 0.0]),
        0.5,
        0.0,
        False,
        100,
        record_steps=100,
        collision_ends=collision_ends,
    )
    hits = np.flatnonzero(np.asarray(stats["collided"]))
    assert hits.size and not bool(ended)
    if collision_ends:
        assert int(steps) == hits[0] + 1 and int(stats["collisions"]) == 1
    else:
        assert int(steps) == 100 and int(stats["collisions"]) == hits.size > 1


def test_the_replay_buffer_keeps_the_newest_transitions():
    replay = rl.Replay.empty(3, 2)
    for i in range(5):
        replay = replay.add(jnp.full(2, i), i, 0.5 * i, jnp.full(2, -i), i % 2 == 0)
    assert int(replay.added) == 5
    # Slots 0..2 hold transitions 3, 4, 2 (the newest overwrite the oldest).
    assert list(np.asarray(replay.actions)) == [3, 4, 2]
    np.testing.assert_array_equal(replay.states[:, 0], [3, 4, 2])
    np.testing.assert_array_equal(replay.next_states[:, 1], [-3, -4, -2])
    assert list(np.asarray(replay.terminals)) == [False, True, True]


def test_a_replay_update_is_one_momentum_step_on_the_drawn_transitions():
    q = rl.init_q(jax.random.key(0), 3, 4, 2)
    velocity = jax.tree.map(lambda a: 0.1 * jnp.ones_like(a), q)
    replay = rl.Replay.empty(8, 3)
    rng = np.random.default_rng(0)
    for i in range(5):  # 5 of 8 slots filled: draws come from those only
        replay = replay.add(rng.uniform(size=3), i % 2, rng.uniform(), rng.uniform(size=3), i == 4)
    agent = rl.Agent(lr=0.05, momentum=0.5, discount=0.9)
    key = jax.random.key(7)
    got_q, got_v = rl.replay_update(q, velocity, replay, key, 6, agent)

    pick = np.asarray(jax.random.randint(key, (6,), 0, 5))
    assert pick.max() < 5

    def loss(params):
        total = 0.0
        for i in pick:
            next_best = jnp.max(rl.q_values(q, replay.next_states[i]))
            target = replay.rewards[i] + jnp.where(replay.terminals[i], 0.0, 0.9 * next_best)
            total += 0.5 * (rl.q_values(params, replay.states[i])[replay.actions[i]] - target) ** 2
        return total / len(pick)

    grads = jax.grad(loss)(q)
    for k in q:
        want_v = 0.5 * velocity[k] - 0.05 * grads[k]
        np.testing.assert_allclose(got_v[k], want_v, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(got_q[k], q[k] + want_v, rtol=1e-5, atol=1e-7)
