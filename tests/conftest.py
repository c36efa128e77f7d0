import os

# Two CPU devices, so sharding over devices is exercised (must precede importing jax).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_force_host_platform_device_count=2")

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_grid_run(tmp_path_factory):
    """A finished tiny grid-world run (results and checkpoints), shared by the tests that
    read trained networks (tests must not change it)."""
    from sweep_helpers import TINY_GRID_WORLD, run_tiny

    return run_tiny("grid_world", TINY_GRID_WORLD, tmp_path_factory.mktemp("grid"))
