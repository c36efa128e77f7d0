"""A sweep killed with SIGKILL at a random point resumes to bit-identical results; after
Ctrl-C it prints the command that goes on."""

import json
import os
import random
import shlex
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from sweep_helpers import ONE_SHAPE

from jaxloc import sweep
from jaxloc.runtime import program

# Twenty chunks, the program of the multi-process tests' sweep (`test_processes`): the
# kill, after at most three checkpoints, lands well before the end.
TWENTY_CHUNKS = ONE_SHAPE.replace("passes = 40", "passes = 400")


def sweep_command(cfg, out, *extra):
    return [
        sys.executable,
        "-m",
        "jaxloc.sweep",
        "grid_world",
        "--config",
        str(cfg),
        "--out",
        str(out),
        "--no-figures",
        *extra,
    ]


def checkpoints(out):
    folder = out / "checkpoints"
    return [p for p in folder.iterdir() if p.name.isdigit()] if folder.is_dir() else []


def test_sigkill_then_resume_is_bit_identical(tmp_path):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(TWENTY_CHUNKS)
    reference = tmp_path / "reference"
    assert sweep.main(sweep_command(cfg, reference)[3:]) == 0

    out = tmp_path / "killed"
    seed = random.randrange(2**32)
    print(f"kill point seed {seed}")  # shown when the test fails, to replay that kill point
    rng = random.Random(seed)
    wait_for = rng.randint(1, 3)  # checkpoints written before the kill
    process = subprocess.Popen(
        sweep_command(cfg, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 300
    while len(checkpoints(out)) < wait_for and process.poll() is None:
        assert time.monotonic() < deadline, "the sweep wrote no checkpoint in time"
        time.sleep(0.05)
    time.sleep(rng.uniform(0.0, 0.3))  # somewhere inside the next chunk
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (out / "metrics.npz").exists()  # it really died before the end

    assert sweep.main(sweep_command(cfg, out, "--resume")[3:]) == 0  # here: nothing to kill
    np.testing.assert_array_equal(
        np.load(out / "metrics.npz")["metrics"], np.load(reference / "metrics.npz")["metrics"]
    )
    assert sorted(int(p.name) for p in checkpoints(out)) == [18, 19, 20]  # old ones pruned
    # The killed run's record stays beside the one that finished, with the checkpoints it
    # wrote (at most one behind, where the kill fell between a checkpoint and the record).
    provenance = json.loads((out / "provenance.json").read_text())
    (killed,) = provenance["earlier"]
    assert provenance["finished"] and provenance["resumed_from_chunk"] >= wait_for
    assert killed["finished"] is None
    assert 0 <= provenance["resumed_from_chunk"] - killed["checkpointed_chunks"] <= 1


def interrupt_at_chunk(monkeypatch, number: int) -> None:
    """Make the `number`-th chunk of the next run raise KeyboardInterrupt (Ctrl-C)."""
    real, calls = program.Program.chunk, []

    def chunk(self, states, first_eval):
        calls.append(first_eval)
        if len(calls) == number:
            raise KeyboardInterrupt
        return real(self, states, first_eval)

    monkeypatch.setattr(program.Program, "chunk", chunk)


@pytest.mark.parametrize("force", [False, True])
def test_ctrl_c_prints_the_command_that_continues(tmp_path, monkeypatch, capsys, force):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(ONE_SHAPE)  # two chunks
    reference = tmp_path / "reference"
    assert sweep.main(sweep_command(cfg, reference)[3:]) == 0
    out = tmp_path / "out"
    first = sweep_command(cfg, out)[3:] + (["--force"] if force else [])
    with monkeypatch.context() as patch:
        interrupt_at_chunk(patch, 2)
        assert sweep.main(first) == 130
    err = capsys.readouterr().err.strip().splitlines()[-1]
    prefix = "interrupted with 1 of 2 chunks checkpointed: continue with python -m jaxloc.sweep "
    assert err.startswith(prefix), err
    again = shlex.split(err[len(prefix) :])
    assert "--resume" in again and "--force" not in again
    assert sweep.main(again) == 0
    np.testing.assert_array_equal(
        np.load(out / "metrics.npz")["metrics"], np.load(reference / "metrics.npz")["metrics"]
    )
    # The provenance keeps the interrupted run's record beside the one that finished it.
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["resumed_from_chunk"] == 1 and provenance["run_seconds"] > 0
    (interrupted,) = provenance["earlier"]
    assert interrupted["command"] == "python -m jaxloc.sweep " + shlex.join(first)
    assert interrupted["interrupted"] and interrupted["finished"] is None
    assert interrupted["checkpointed_chunks"] == 1 and interrupted["resumed_from_chunk"] is None


def test_ctrl_c_during_a_save_waits_for_it(tmp_path, monkeypatch, capsys):
    """Ctrl-C while the first checkpoint is written: the save completes, is counted in the
    message and the record, and the run resumes from it."""
    from jaxloc.runtime import checkpoints as checkpoints_module

    cfg = tmp_path / "sweep.toml"
    cfg.write_text(ONE_SHAPE)  # two chunks
    out = tmp_path / "out"
    real = checkpoints_module.Checkpoints.save

    def save(self, step, tree):
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the save is under way
        real(self, step, tree)

    with monkeypatch.context() as patch:
        patch.setattr(checkpoints_module.Checkpoints, "save", save)
        # Python's own handler, which a test worker may have replaced.
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            assert sweep.main(sweep_command(cfg, out)[3:]) == 130
        finally:
            signal.signal(signal.SIGINT, previous)
    lines = capsys.readouterr().err.strip().splitlines()
    assert "Ctrl-C: finishing checkpoint 1 first" in "\n".join(lines)
    assert lines[-1].startswith("interrupted with 1 of 2 chunks checkpointed"), lines[-1]
    assert [p.name for p in checkpoints(out)] == ["1"]
    assert json.loads((out / "provenance.json").read_text())["checkpointed_chunks"] == 1
    assert sweep.main(sweep_command(cfg, out, "--resume")[3:]) == 0


def test_a_second_ctrl_c_stops_at_once_and_an_ignored_one_stays_ignored(capsys):
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        reached = []
        with pytest.raises(KeyboardInterrupt), sweep.interrupts_held("saving"):
            os.kill(os.getpid(), signal.SIGINT)
            reached.append("after the first")
            os.kill(os.getpid(), signal.SIGINT)
            reached.append("after the second")
        assert reached == ["after the first"]
        assert "Ctrl-C: saving first (Ctrl-C again to stop at once)" in capsys.readouterr().err
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with sweep.interrupts_held("saving"):
            os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_before_the_first_checkpoint_says_to_start_over(tmp_path, monkeypatch, capsys):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(ONE_SHAPE)
    command = sweep_command(cfg, tmp_path / "out")[3:]
    with monkeypatch.context() as patch:
        interrupt_at_chunk(patch, 1)
        assert sweep.main(command) == 130
    err = capsys.readouterr().err
    assert "nothing to resume; run the same command with --force" in err, err
    assert sweep.main(command) == 2  # config.json is there: a plain rerun is refused
    assert sweep.main(command + ["--force"]) == 0


def test_the_interrupt_message_in_each_phase():
    argv = ["grid_world", "--out", "r", "--force"]
    # A resumed run before it restored, or a run stopped before it changed --out.
    assert "nothing was lost; run the same command again" in sweep.interrupted_message(
        argv, None, 4
    )
    assert sweep.interrupted_message(["grid_world"], 0, 4).endswith(
        "run the same command with --force to start again"
    )
    assert sweep.interrupted_message(argv, 0, 4).endswith("run the same command to start again")
    assert sweep.interrupted_message(argv, 3, 4) == (
        "interrupted with 3 of 4 chunks checkpointed: continue with python -m jaxloc.sweep "
        "grid_world --out r --resume"
    )
    assert sweep.interrupted_message(["grid_world", "--resume"], 2, 4).endswith(
        "grid_world --resume"
    )  # not twice
    with pytest.raises(sweep.UsageError):  # so the printed command can drop --force by name
        sweep.parse_args(["grid_world", "--forc"])
