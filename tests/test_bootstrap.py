"""Bootstrapping (`grid_world_bootstrap`): the acceptance rule on hand-made drives, a round
adds exactly the accepted drives, with acceptance off the loop is bit for bit the plain
one-log training run, and a resumed run is bit-identical."""

import dataclasses
import shutil

import jax.numpy as jnp
import numpy as np
import pytest
from sweep_helpers import ONE_SHAPE, run_tiny

from jaxloc import sweep
from jaxloc.experiments import grid_world_bootstrap as bootstrap
from jaxloc.runtime.config import ConfigError
from jaxloc.runtime.results import load_metrics


def test_accepted_drives_take_the_next_slots_in_attempt_order():
    completed = jnp.array([False, True, True, False, True, True])
    slots, added = bootstrap.accepted_slots(completed, 2, max_added=3, max_logs=10)
    assert int(added) == 3
    np.testing.assert_array_equal(slots, [10, 2, 3, 10, 4, 10])  # 10: dropped
    # The training set's bound: one slot left.
    slots, added = bootstrap.accepted_slots(completed, 9, max_added=3, max_logs=10)
    assert int(added) == 1
    np.testing.assert_array_equal(slots, [10, 9, 10, 10, 10, 10])
    # No completed drive, or a full set: nothing is added.
    for completed_, count in ((jnp.zeros(6, bool), 2), (completed, 10)):
        slots, added = bootstrap.accepted_slots(completed_, count, max_added=3, max_logs=10)
        assert int(added) == 0 and np.all(np.asarray(slots) == 10)


def hand_made_state(max_logs=5, rows=6, n_in=3):
    """A state with one teacher log (length 4) in the bootstrap arm's own set."""
    own_x = np.zeros((max_logs, rows, n_in), np.float32)
    own_x[0, :4] = 9.0
    return {
        "logs": jnp.array([1, 1, 1, 3], jnp.int32),
        "own_x": jnp.asarray(own_x),
        "own_len": jnp.array([4, 0, 0, 0, 0], jnp.int32),
        "own_cells": jnp.full((max_logs, rows, 2), -1, jnp.int32),
        "own_round": jnp.array([-1, -2, -2, -2, -2], jnp.int32),
    }


@pytest.mark.parametrize("accept", [True, False])
def test_a_round_adds_exactly_the_completed_drives(accept):
    rng = np.random.default_rng(0)
    attempts, drive_rows = 4, 5  # drives are a row shorter than the set's rows
    x = rng.uniform(size=(attempts, drive_rows, 3)).astype(np.float32)
    length = np.array([5, 3, 4, 2], np.int32)
    cells = rng.integers(0, 30, size=(attempts, drive_rows, 2)).astype(np.int32)
    completed = jnp.array([False, True, False, True])
    b = bootstrap.BootstrapSection(max_added=10, max_logs=5, accept=accept)
    state = hand_made_state()
    new, added = bootstrap.grow(state, completed, x, length, cells, 7, b)
    if not accept:
        assert int(added) == 0
        for name, value in state.items():
            np.testing.assert_array_equal(new[name], value, err_msg=name)
        return
    assert int(added) == 2
    np.testing.assert_array_equal(new["logs"], [3, 1, 3, 3])  # teacher_logs grows alike
    np.testing.assert_array_equal(new["own_len"], [4, 3, 2, 0, 0])
    np.testing.assert_array_equal(new["own_round"], [-1, 7, 7, -2, -2])
    np.testing.assert_array_equal(new["own_x"][0], state["own_x"][0])  # the teacher's log
    for slot, attempt in ((1, 1), (2, 3)):
        np.testing.assert_array_equal(new["own_x"][slot, :drive_rows], x[attempt])
        np.testing.assert_array_equal(new["own_x"][slot, drive_rows:], 0.0)
        np.testing.assert_array_equal(new["own_cells"][slot, :drive_rows], cells[attempt])
        np.testing.assert_array_equal(new["own_cells"][slot, drive_rows:], -1)
    np.testing.assert_array_equal(new["own_x"][3:], 0.0)


BOOTSTRAP = (
    ONE_SHAPE.replace("train_logs = [1, 2]\n", "")
    + """
[bootstrap]
first_logs = 1
compare_logs = 2
max_added = 2
max_logs = 3
accept = false
"""
)


def test_without_acceptance_every_arm_is_the_plain_one_log_run(tmp_path):
    plain_folder, boot_folder = tmp_path / "plain", tmp_path / "bootstrap"
    plain_folder.mkdir(), boot_folder.mkdir()
    one_log = ONE_SHAPE.replace("train_logs = [1, 2]", "train_logs = [1]")
    plain = run_tiny("grid_world", one_log, plain_folder)
    boot = run_tiny("grid_world_bootstrap", BOOTSTRAP, boot_folder)
    want, got = load_metrics(plain), load_metrics(boot)
    np.testing.assert_array_equal(got["seed"], want["seed"])
    pairs = {
        "control_completion": "completion",
        "control_distance": "distance",
        "test": "test",
        "train_loss": "train_loss",
    }
    names, grid_names = list(got["metric_names"]), list(want["metric_names"])
    for arm in ("bootstrap", "passes_only", "teacher_logs"):
        for grid_name, name in pairs.items():
            np.testing.assert_array_equal(
                got["metrics"][..., names.index(f"{name}_{arm}")],
                want["metrics"][..., grid_names.index(grid_name)],
                err_msg=f"{name}_{arm}",
            )
    assert np.all(got["metrics"][..., names.index("added")] == 0)
    assert np.all(got["metrics"][..., names.index("logs_teacher_start")] == 2)

    # An interrupted run (the newest checkpoint lost) resumes bit for bit.
    first_drives = dict(np.load(boot / "added_drives.npz"))
    newest = max(
        (p for p in (boot / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name)
    )
    shutil.rmtree(newest)
    args = ["grid_world_bootstrap", "--config", str(boot_folder / "sweep.toml"), "--out", str(boot)]
    assert sweep.main([*args, "--resume", "--no-figures"]) == 0
    np.testing.assert_array_equal(load_metrics(boot)["metrics"], got["metrics"])
    for name, value in np.load(boot / "added_drives.npz").items():
        np.testing.assert_array_equal(value, first_drives[name], err_msg=name)


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"bootstrap": {"first_logs": 4, "max_logs": 3}}, "bootstrap.first_logs (4) exceeds"),
        ({"bootstrap": {"max_added": 0}}, "bootstrap.max_added must be > 0"),
        ({"world": {"command_chosen": "after_sensing"}}, "must be before_sensing"),
        ({"eval": {"control_max_steps": 200}}, "must be below world.max_log_len (200)"),
        ({"training": {"bias_init": "uniform"}}, "not supported by the grid_world_bootstrap"),
    ],
)
def test_bad_settings_are_refused_by_name(change, words):
    cfg = bootstrap.Config()
    for section, values in change.items():
        cfg = dataclasses.replace(
            cfg, **{section: dataclasses.replace(getattr(cfg, section), **values)}
        )
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        bootstrap.validate(cfg)
