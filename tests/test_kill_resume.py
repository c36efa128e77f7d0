"""A sweep killed with SIGKILL at a random point resumes to bit-identical results."""

import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
from sweep_helpers import TINY_GRID_WORLD

from jaxloc import sweep

# Six chunks of 400 passes (about a second each): the kill lands well before the end.
SIX_CHUNKS = TINY_GRID_WORLD.replace("passes = 40", "passes = 2400").replace(
    "chunk_passes = 20", "chunk_passes = 400")


def sweep_command(cfg, out, *extra):
    return [sys.executable, "-m", "jaxloc.sweep", "grid_world", "--config", str(cfg),
            "--out", str(out), "--no-figures", *extra]


def checkpoints(out):
    folder = out / "checkpoints"
    return [p for p in folder.iterdir() if p.name.isdigit()] if folder.is_dir() else []


def test_sigkill_then_resume_is_bit_identical(tmp_path):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SIX_CHUNKS)
    reference = tmp_path / "reference"
    assert sweep.main(sweep_command(cfg, reference)[3:]) == 0

    out = tmp_path / "killed"
    rng = random.Random()
    wait_for = rng.randint(1, 3)  # checkpoints written before the kill
    process = subprocess.Popen(sweep_command(cfg, out), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while len(checkpoints(out)) < wait_for and process.poll() is None:
        assert time.monotonic() < deadline, "the sweep wrote no checkpoint in time"
        time.sleep(0.05)
    time.sleep(rng.uniform(0.0, 0.3))  # somewhere inside the next chunk
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (out / "metrics.npz").exists()  # it really died before the end

    done = subprocess.run(sweep_command(cfg, out, "--resume"), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    np.testing.assert_array_equal(np.load(out / "metrics.npz")["metrics"],
                                  np.load(reference / "metrics.npz")["metrics"])
    assert sorted(int(p.name) for p in checkpoints(out)) == [4, 5, 6]  # old ones pruned
