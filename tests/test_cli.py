"""Importing jaxloc leaves the environment alone; the commands ask for one CPU device per
core (`cli.use_every_core`) only where that still applies."""

import os
import subprocess
import sys

import pytest


def run_python(code: str, **env) -> str:
    """Run `code` in a fresh interpreter whose XLA_FLAGS is `env`'s (unset by default)."""
    clean = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run(
        [sys.executable, "-c", code],
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def test_importing_jaxloc_changes_no_environment_variable():
    # JAX and gymnax set a few variables of their own as they are imported: compare after.
    out = run_python(
        "import os, jax, gymnax\n"
        "before = dict(os.environ)\n"
        "import jaxloc, jaxloc.sweep, jaxloc.ablation\n"
        "changed = {k for k in {*before, *os.environ} if before.get(k) != os.environ.get(k)}\n"
        "print(sorted(changed), 'XLA_FLAGS' in os.environ)\n"
    )
    assert out == "[] False"


def test_use_every_core_asks_for_one_device_per_core():
    out = run_python(
        "import os\n"
        "from jaxloc.runtime import cli\n"
        "cli.use_every_core()\n"
        "import jax\n"
        "print(os.environ['XLA_FLAGS'], len(jax.devices('cpu')))\n"
    )
    assert out == f"--xla_force_host_platform_device_count={os.cpu_count()} {os.cpu_count()}"


@pytest.mark.parametrize("module", ["jaxloc.sweep", "jaxloc.ablation"])
def test_the_commands_use_every_core(module):
    # As `python -m MODULE` runs it, whatever its imports start (gymnax starts JAX).
    out = run_python(
        "import os, runpy, sys\n"
        f"sys.argv = [{module!r}, '--help']\n"
        "try:\n"
        f"    runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
        "except SystemExit:\n"
        "    pass\n"
        "import jax\n"
        "print(os.environ['XLA_FLAGS'], len(jax.devices('cpu')))\n"
    )
    count = os.cpu_count()
    assert out.splitlines()[-1] == f"--xla_force_host_platform_device_count={count} {count}"


@pytest.mark.parametrize("flags", ["--xla_force_host_platform_device_count=3", "--xla_dummy=1"])
def test_a_count_already_asked_for_or_other_flags_stay(flags):
    out = run_python(
        "import os\nfrom jaxloc.runtime import cli\n"
        "cli.use_every_core()\nprint(os.environ['XLA_FLAGS'])",
        XLA_FLAGS=flags,
    )
    if "device_count" in flags:
        assert out == flags
    else:
        assert out == f"{flags} --xla_force_host_platform_device_count={os.cpu_count()}"


def test_nothing_changes_once_jax_has_started():
    out = run_python(
        "import os, jax\n"
        "jax.devices()\n"
        "from jaxloc.runtime import cli\n"
        "cli.use_every_core()\n"
        "print('XLA_FLAGS' in os.environ)\n"
    )
    assert out == "False"


def test_the_console_script_runs_the_commands(tmp_path):
    """`jaxloc COMMAND ...` is `python -m jaxloc.COMMAND ...`; installed beside python."""
    script = os.path.join(os.path.dirname(sys.executable), "jaxloc")
    assert os.path.isfile(script), "pip install -e . installs the jaxloc console script"
    shown = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=300)
    assert shown.returncode == 0 and "jaxloc {sweep,ablation,plots," in shown.stdout
    for argv, message in (
        (["nope"], "error: unknown command 'nope'"),
        ([], "error: no command given"),
        (["sweep", "nope"], "error: unknown sweep 'nope'"),
    ):
        proc = subprocess.run([script, *argv], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and proc.stderr.strip().splitlines()[-1].startswith(message)
    # A command's own parser and work: the figures of a folder with no run.
    proc = subprocess.run(
        [sys.executable, "-m", "jaxloc", "plots", "grid_world", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2 and "error:" in proc.stderr and str(tmp_path) in proc.stderr
