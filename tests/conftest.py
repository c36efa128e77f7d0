import os
import shutil
import tempfile

# Two CPU devices, so sharding over devices is exercised (must precede importing jax).
# The tests' programs are tiny, so compiling them is most of the suite's time: LLVM's
# lowest optimization level compiles about a third faster. Its floating-point results
# differ from the default level's in the last bits (up to 2e-6 in a tiny sweep's
# metrics), so every program a test compares is compiled under it: subprocesses inherit
# both flags.
_FLAGS = {
    "xla_force_host_platform_device_count": "2",
    "xla_backend_optimization_level": "0",
}
for _name, _value in _FLAGS.items():
    if _name not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + f" --{_name}={_value}"

# One persistent compilation cache for the whole test run (a temporary folder, unless
# JAX_COMPILATION_CACHE_DIR names one to keep): many tests compile the same tiny sweep
# programs, in the xdist workers and in the subprocesses they start (all inherit this
# environment from the process that made the folder). A size limit turns on JAX's file
# lock, so that no process reads an entry another is still writing.
_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="jaxloc-tests-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_CACHE
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(4 * 2**30))

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")


import pytest  # noqa: E402


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def tiny_grid_run(tmp_path_factory):
    """A finished tiny grid-world run (results and checkpoints), shared by the tests that
    read trained networks (tests must not change it)."""
    from sweep_helpers import TINY_SOURCE, run_tiny

    return run_tiny("grid_world", TINY_SOURCE, tmp_path_factory.mktemp("grid"))


@pytest.fixture(scope="session")
def tiny_sonar_run(tmp_path_factory):
    """A finished tiny sonar run (results and checkpoints), shared by the tests that read
    its trained networks (tests must not change it): only the largest networks, which
    the sweeps over a sonar run read."""
    from sweep_helpers import run_tiny
    from test_sonar_sweep import TINY_SONAR

    largest = TINY_SONAR.replace("horizons = [1, 4]", "horizons = [4]")
    largest = largest.replace("hidden = [3, 5]", "hidden = [5]")
    assert largest.count("[4]") == 1 and largest.count("[5]") == 1
    return run_tiny("sonar", largest, tmp_path_factory.mktemp("sonar"))
