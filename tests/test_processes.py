"""One sweep over two processes (one CPU device each, JAX's distributed runtime on this
machine): a process killed mid-run stops the other with one line, and the run resumes in
one or two processes to the bits of a one-process run with two devices; bad starts (a
refused folder, disagreeing processes, a taken port) stop every process with exit code 2
and one line before any work."""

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
from sweep_helpers import ONE_SHAPE

from jaxloc import sweep

# Twenty short chunks: a kill after the first checkpoint lands well before the end.
TWENTY_CHUNKS = ONE_SHAPE.replace("passes = 40", "passes = 400")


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


def start_two(cfg, out, *extra, second=()):
    """The two processes of a run, started together; `second` adds options to process 1."""
    port = free_port()
    timeouts = ["--connect-timeout", "120", "--heartbeat-timeout", "30"]
    return [
        subprocess.Popen(
            command(cfg, out, "--coordinator", f"127.0.0.1:{port}", *extra)
            + ["--num-processes", "2", "--process-id", str(i), *timeouts]
            + (list(second) if i else []),
            env=cpu_devices(1),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]


def kill_after_checkpoint(processes, out, victim, number=1):
    """SIGKILL `victim` once `out` holds checkpoint `number`; the others' `finish`."""
    deadline = time.monotonic() + 300
    while not (out / "checkpoints" / str(number)).is_dir():
        assert all(p.poll() is None for p in processes), processes[0].stderr.read()
        assert time.monotonic() < deadline, "the run wrote no checkpoint in time"
        time.sleep(0.05)
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait()
    return [finish(p) for p in processes if p is not victim]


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


def test_a_killed_process_stops_the_other_and_one_process_resumes(runs):
    folder, cfg, reference = runs
    out = folder / "killed"
    first, second = start_two(cfg, out)
    ((code, _, stderr),) = kill_after_checkpoint([first, second], out, second)
    assert code == 1, stderr
    message = stderr.strip().splitlines()[-1]
    assert message.startswith("error: process 0 of 2: another process stopped"), message
    assert message.endswith("resume it with --resume"), message
    assert not (out / "metrics.npz").exists()

    assert sweep.main(command(cfg, out, "--resume")[3:]) == 0  # in this process: two devices
    np.testing.assert_array_equal(metrics(out), metrics(reference))
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["resumed_from_chunk"] >= 1 and "processes" not in provenance
    (killed,) = provenance["earlier"]
    assert len(killed["processes"]) == 2 and killed["finished"] is None
    # The killed run's record counts the checkpoints it wrote (at most one behind, where
    # the kill fell between a checkpoint and the record).
    assert 1 <= killed["checkpointed_chunks"] <= provenance["resumed_from_chunk"]
    assert killed["checkpointed_chunks"] >= provenance["resumed_from_chunk"] - 1


def newest_checkpoint(out) -> int:
    return max(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())


def test_two_processes_resume_a_killed_one_process_run_and_then_a_killed_two_process_run(runs):
    """1 -> 2 -> 2 processes, each run killed after a checkpoint of its own: the same
    bits as one process with two devices, and process 0 writes the results."""
    folder, cfg, reference = runs
    out = folder / "one_then_two"
    alone = subprocess.Popen(
        command(cfg, out), env=cpu_devices(2), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    kill_after_checkpoint([alone], out, alone)
    alone_wrote = newest_checkpoint(out)
    first, second = start_two(cfg, out, "--resume")
    kill_after_checkpoint([first, second], out, first, alone_wrote + 1)
    two_wrote = newest_checkpoint(out)
    done = [finish(p) for p in start_two(cfg, out, "--resume")]
    for code, _, stderr in done:
        assert code == 0, stderr
    np.testing.assert_array_equal(metrics(out), metrics(reference))
    assert f"process 1 done: process 0 writes the results in {out}" in done[1][1]
    provenance = json.loads((out / "provenance.json").read_text())
    assert [p["process"] for p in provenance["processes"]] == [0, 1]
    assert all(len(p["devices"]) == 1 for p in provenance["processes"])
    assert len(provenance["devices"]) == 2
    alone_record, two_record = provenance["earlier"]
    assert "processes" not in alone_record
    assert len(two_record["processes"]) == 2 and two_record["finished"] is None
    # Each record counts the checkpoints its run wrote, at most one behind (where the kill
    # fell between a checkpoint and the record).
    assert alone_wrote - 1 <= alone_record["checkpointed_chunks"] <= alone_wrote
    assert two_wrote - 1 <= two_record["checkpointed_chunks"] <= two_wrote
    assert two_wrote > alone_wrote and provenance["finished"]


def one_line_errors(done):
    """The exit codes of `finish`ed processes, and each one's only line on stderr."""
    lines = [stderr.strip().splitlines() for _, _, stderr in done]
    assert all(len(lines_) == 1 for lines_ in lines), [stderr for _, _, stderr in done]
    return [code for code, _, _ in done], [lines_[0] for lines_ in lines]


def test_a_refused_folder_stops_every_process_before_any_work(runs):
    folder, cfg, reference = runs
    before = sorted(p.name for p in reference.iterdir())
    codes, lines = one_line_errors([finish(p, 120) for p in start_two(cfg, reference)])
    assert codes == [2, 2]
    assert lines[0].startswith(f"error: {reference} already holds results"), lines[0]
    assert lines[1] == lines[0].replace("error: ", "error: process 0: ", 1)
    assert sorted(p.name for p in reference.iterdir()) == before


def test_processes_given_other_counts_or_sweeps_stop_together(runs, tmp_path):
    folder, cfg, _ = runs
    other = tmp_path / "other.toml"
    other.write_text(TWENTY_CHUNKS.replace("root_seed = 3", "root_seed = 4"))
    assert other.read_text() != cfg.read_text()
    for second, message in [
        (["--num-processes", "3"], "process 1 was started with --num-processes 3, but the run"),
        (["--config", str(other)], "process 1 was given another sweep, sweep file or options"),
    ]:
        out = tmp_path / "out"
        codes, lines = one_line_errors([finish(p, 120) for p in start_two(cfg, out, second=second)])
        assert codes == [2, 2] and all(message in line for line in lines), lines
        assert not out.exists()


def test_a_taken_coordinator_port_exits_2_with_one_line(tmp_path):
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        done = subprocess.run(
            command(tmp_path / "sweep.toml", tmp_path / "out")
            + ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "0"],
            env=cpu_devices(1),
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"error: --coordinator 127.0.0.1:{port}: port {port} is taken")
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "out").exists()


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
