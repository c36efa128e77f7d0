"""A tiny grid-world sweep file for tests: every configuration axis, seconds to run."""

TINY_GRID_WORLD = """
[sweep]
seeds = 2
passes = 40
eval_every = 10
chunk_passes = 20
root_seed = 3

[grid]
horizons = [1, 3]
hidden = [3, 5]
train_logs = [1, 2]

[training]
lr = 0.01
momentum = 0.5

[eval]
test_logs = 2
overlapping_logs = 2
different_logs = 2
control_attempts = 4
control_max_steps = 40

[quick.sweep]
passes = 20
"""


# One shape group (its rows still differ in training logs and seeds): for the tests whose
# subject is the run itself (stopping, resuming, processes), a quarter of the compiling.
ONE_SHAPE = TINY_GRID_WORLD.replace("horizons = [1, 3]", "horizons = [3]").replace(
    "hidden = [3, 5]", "hidden = [5]"
)


# The finished run the learner sweeps and analyses read (`conftest.tiny_grid_run`): one
# hidden size, so each of them compiles one group of 3-step networks.
TINY_SOURCE = TINY_GRID_WORLD.replace("hidden = [3, 5]", "hidden = [5]")


def run_tiny(name: str, text: str, folder):
    """Run sweep `name` from the sweep file `text` into `folder/run` (no figures)."""
    from jaxloc import sweep

    (folder / "sweep.toml").write_text(text)
    out = folder / "run"
    assert (
        sweep.main(
            [name, "--config", str(folder / "sweep.toml"), "--out", str(out), "--no-figures"]
        )
        == 0
    )
    return out
