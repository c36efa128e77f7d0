"""One sweep over two processes (one CPU device each, JAX's distributed runtime on this
machine): the metrics of a one-process run with two devices; a process killed mid-run
stops the other with one line, and the run resumes in one process to the same bits."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from sweep_helpers import TINY_GRID_WORLD

from jaxloc import sweep

# Twenty short chunks: a kill after the first checkpoint lands well before the end.
TWENTY_CHUNKS = TINY_GRID_WORLD.replace("passes = 40", "passes = 400")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_devices(count: int) -> dict:
    """The environment of a process with `count` CPU devices. Two in all, as many as the
    reference run has, so that `auto` picks the same batch strategies for every run."""
    flags = os.environ.get("XLA_FLAGS", "").split()
    flags = [f for f in flags if "xla_force_host_platform_device_count" not in f]
    flags.append(f"--xla_force_host_platform_device_count={count}")
    return {**os.environ, "XLA_FLAGS": " ".join(flags)}


def command(cfg, out, *extra):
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


def start_two(cfg, out):
    """The two processes of a run, started together."""
    cluster = ["--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2"]
    timeouts = ["--connect-timeout", "120", "--heartbeat-timeout", "30"]
    return [
        subprocess.Popen(
            command(cfg, out, *cluster, "--process-id", str(i), *timeouts),
            env=cpu_devices(1),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]


def finish(process, timeout=300):
    stdout, stderr = process.communicate(timeout=timeout)
    return process.returncode, stdout, stderr


def metrics(out):
    return np.load(out / "metrics.npz")["metrics"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The sweep file and a one-process run of it (two devices, in this process)."""
    assert len(jax.devices()) == 2
    folder = tmp_path_factory.mktemp("processes")
    cfg = folder / "sweep.toml"
    cfg.write_text(TWENTY_CHUNKS)
    reference = folder / "reference"
    assert sweep.main(command(cfg, reference)[3:]) == 0
    return folder, cfg, reference


def test_two_processes_give_the_metrics_of_one(runs):
    folder, cfg, reference = runs
    out = folder / "two"
    done = [finish(p) for p in start_two(cfg, out)]
    for code, _, stderr in done:
        assert code == 0, stderr
    np.testing.assert_array_equal(metrics(out), metrics(reference))
    assert f"process 1 done: process 0 writes the results in {out}" in done[1][1]
    provenance = json.loads((out / "provenance.json").read_text())
    assert [p["process"] for p in provenance["processes"]] == [0, 1]
    assert all(len(p["devices"]) == 1 for p in provenance["processes"])
    assert len(provenance["devices"]) == 2


def test_a_killed_process_stops_the_other_and_one_process_resumes(runs):
    folder, cfg, reference = runs
    out = folder / "killed"
    first, second = start_two(cfg, out)
    deadline = time.monotonic() + 300
    while not (out / "checkpoints" / "1").is_dir():
        assert first.poll() is None and second.poll() is None, first.stderr.read()
        assert time.monotonic() < deadline, "the run wrote no checkpoint in time"
        time.sleep(0.05)
    os.kill(second.pid, signal.SIGKILL)
    second.wait()
    code, _, stderr = finish(first)
    assert code == 1, stderr
    message = stderr.strip().splitlines()[-1]
    assert message.startswith("error: process 0 of 2: another process stopped"), message
    assert message.endswith("resume it with --resume"), message
    assert not (out / "metrics.npz").exists()

    resumed = subprocess.run(
        command(cfg, out, "--resume"), env=cpu_devices(2), capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr
    np.testing.assert_array_equal(metrics(out), metrics(reference))
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["resumed_from_chunk"] >= 1 and "processes" not in provenance
    (killed,) = provenance["earlier"]
    assert len(killed["processes"]) == 2 and killed["finished"] is None


def test_an_unreachable_coordinator_exits_2_with_one_line(tmp_path):
    started = time.monotonic()
    done = subprocess.run(
        command(tmp_path / "sweep.toml", tmp_path / "out")
        + ["--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2"]
        + ["--process-id", "1", "--connect-timeout", "2"],
        env=cpu_devices(1),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert done.stderr.startswith("error: cannot reach the coordinator 127.0.0.1:")
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "out").exists()
    assert time.monotonic() - started < 120


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--process-id", "1"], "--coordinator, --num-processes missing"),
        (["--num-processes", "2", "--coordinator", "h:1"], "--process-id missing"),
        (
            ["--coordinator", "h:1", "--num-processes", "2", "--process-id", "2"],
            "--process-id 2 is out of range 0 to 1",
        ),
        (
            ["--coordinator", "h", "--num-processes", "2", "--process-id", "0"],
            "--coordinator 'h' is not HOST:PORT",
        ),
        (
            ["--coordinator", "h:99999", "--num-processes", "2", "--process-id", "0"],
            "is not HOST:PORT",
        ),
        (["--num-processes", "0", "--coordinator", "h:1", "--process-id", "0"], "at least 1"),
        (["--connect-timeout", "0"], "--connect-timeout must be at least 1 second"),
    ],
)
def test_bad_cluster_options_exit_2(tmp_path, capsys, flags, message):
    assert sweep.main(["grid_world", "--out", str(tmp_path / "out"), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err, err
    assert not (tmp_path / "out").exists()


def test_a_single_process_run_initialises_no_runtime():
    from jaxloc.runtime import distributed

    plain = distributed.parse_known(["grid_world", "--quick"])
    assert distributed.settings(plain) is None
    single = distributed.parse_known(["--coordinator", "h:1", "--num-processes", "1"])
    single.process_id = 0
    assert distributed.settings(single) is None
