import os

# Two CPU devices, so sharding over devices is exercised (must precede importing jax).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_force_host_platform_device_count=2")

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
