"""`python -m jaxloc.ablation`: variants of a sweep run on the same seeds, each a sweep run
of its own, and a summary that compares them seed by seed."""

import dataclasses
import json
import tomllib

import numpy as np
import pytest

from jaxloc import ablation
from jaxloc.experiments import grid_world
from jaxloc.runtime import config, results

BASE = """
[sweep]
seeds = 2
passes = 20
eval_every = 10
chunk_passes = 20
root_seed = 3

[grid]
horizons = [1]
hidden = [3]
train_logs = [1, 2]

[training]
lr = 0.05

[eval]
test_logs = 2
overlapping_logs = 2
different_logs = 2
control_attempts = 4
control_max_steps = 40
"""

ABLATION = """
sweep = "grid_world"
base = "base.toml"

[common.sweep]
passes = 40

[variants.paper]

[variants.after_sensing.world]
command_chosen = "after_sensing"
"""


def write(tmp_path, ablation_text):
    (tmp_path / "base.toml").write_text(BASE)
    (tmp_path / "ablation.toml").write_text(ablation_text)
    return ["x", "--config", str(tmp_path / "ablation.toml"), "--out", str(tmp_path / "out")]


def test_variants_run_as_sweeps_and_compare_seed_by_seed(tmp_path, capsys):
    args = write(tmp_path, ABLATION)
    assert ablation.main(args + ["--no-figures"]) == 0
    out = tmp_path / "out"
    finals = {}
    for name in ("paper", "after_sensing"):
        folder = out / name
        # The sweep file written beside the run is the run's configuration.
        written = tomllib.loads((folder / "sweep.toml").read_text())
        cfg = config.from_dict(grid_world.Config, written)
        assert config.matches(json.loads((folder / "config.json").read_text()), cfg)
        assert cfg.sweep.passes == 40
        arrays = results.load_metrics(folder)
        names = list(arrays["metric_names"])
        finals[name] = arrays["metrics"][:, -1, names.index("test")]
        assert json.loads((folder / "provenance.json").read_text())["command"].startswith(
            "python -m jaxloc.sweep grid_world --config"
        )
    assert (
        tomllib.loads((out / "after_sensing" / "sweep.toml").read_text())["world"]["command_chosen"]
        == "after_sensing"
    )
    assert not np.array_equal(finals["paper"], finals["after_sensing"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reference"] == "paper"
    arrays = results.load_metrics(out / "paper")
    for cid, entry in enumerate(summary["configurations"]):
        rows = arrays["config_id"] == cid
        diff = finals["after_sensing"][rows] - finals["paper"][rows]
        stats = entry["variants"]["after_sensing"]["test"]
        np.testing.assert_allclose(stats["diff_mean"], diff.mean(), rtol=1e-5)
        assert stats["higher"] + stats["lower"] <= 2
        assert entry["variants"]["paper"]["test"]["diff_mean"] == 0.0
    assert "after_sensing" in (out / "summary.md").read_text()

    # Nothing is replaced without a flag; --resume keeps finished variants as they are.
    before = (out / "paper" / "metrics.npz").read_bytes()
    assert ablation.main(args) == 2
    assert "already holds variants" in capsys.readouterr().err
    assert ablation.main(args + ["--resume", "--only", "paper"]) == 0
    assert "paper: finished, kept" in capsys.readouterr().err
    assert (out / "paper" / "metrics.npz").read_bytes() == before
    assert (out / "figures").is_dir()  # the summary's figures (drawn without --no-figures)


def test_variants_that_break_the_pairing_are_refused_before_anything_is_written(tmp_path, capsys):
    args = write(tmp_path, ABLATION + "\n[variants.more_seeds.sweep]\nseeds = 3\n")
    assert ablation.main(args) == 2
    assert "changes the seeds" in capsys.readouterr().err
    args = write(tmp_path, ABLATION + "\n[variants.bad.world]\ncommand_chosen = 'never'\n")
    assert ablation.main(args) == 2
    assert "variant bad: world.command_chosen" in capsys.readouterr().err
    assert ablation.main(args[:3] + ["--only", "nope", "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()


def test_the_measurement_ablation_varies_only_the_rules_and_the_contrast():
    protocol = grid_world.Config().world
    for quick in (False, True):
        loaded = ablation.load(ablation.SWEEPS / "measurement.toml", quick=quick)
        worlds = {name: cfg.world for name, (_, cfg) in loaded.variants.items()}
        stretched = dataclasses.replace(protocol, contrast="stretch")
        assert worlds == {
            "paper": protocol,
            "stretched_world": stretched,
            "stretched_on_path": dataclasses.replace(stretched, progress="on_path"),
        }
    assert (protocol.progress, protocol.contrast) == ("band", "equalize")


def test_the_shipped_ablation_file_loads_in_both_profiles():
    for quick in (False, True):
        loaded = ablation.load(ablation.SWEEPS / "fidelity.toml", quick=quick)
        assert next(iter(loaded.variants)) == "paper"
        paper = loaded.variants["paper"][1]
        assert paper.training == grid_world.Config().training  # the reference is the protocol
        earlier = dataclasses.replace(grid_world.Config().world, contrast="stretch")
        assert paper.world == dataclasses.replace(earlier, progress="on_path")  # as run


def test_a_variant_stopped_before_its_first_checkpoint_starts_again(tmp_path, capsys):
    args = write(tmp_path, ABLATION) + ["--no-figures", "--only", "paper"]
    assert ablation.main(args) == 0
    folder = tmp_path / "out" / "paper"
    before = (folder / "metrics.npz").read_bytes()
    # What a run killed before its first checkpoint leaves: its config.json, no checkpoint.
    (folder / "metrics.npz").unlink()
    for path in sorted((folder / "checkpoints").rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    assert (
        ablation.variant_state(
            folder, ablation.load(tmp_path / "ablation.toml").variants["paper"][1]
        )
        == "started"
    )
    assert ablation.main(args + ["--resume"]) == 0
    assert "--out" in capsys.readouterr().err
    assert (folder / "metrics.npz").read_bytes() == before  # the same run, bit for bit


def test_the_learner_ablation_varies_only_the_task_the_reward_or_ppo():
    """`sweeps/learner_ablation.toml` (its source run is not in the repository, so it is
    read as TOML): its reference is the PPO sweep's own with PureJaxRL's entropy bonus,
    each other variant changes fields of the task, the reward or PPO, all valid."""
    from jaxloc.experiments.learner_common import TaskSection
    from jaxloc.learners.ppo import PPOConfig
    from jaxloc.tasks.anticipation import REWARD_ERRORS, Thresholds

    table = tomllib.loads((ablation.SWEEPS / "learner_ablation.toml").read_text())
    assert table["sweep"] == "grid_world_ppo" and table["variants"]["paper"] == {}
    assert table["common"]["ppo"] == {"ent_coef": 0.01}
    for name, variant in table["variants"].items():
        assert set(variant) <= {"task", "reward", "ppo"}, name
        assert bool(variant) == (name != "paper"), name
        task = TaskSection(**variant.get("task", {}))  # a typo would be a TypeError
        assert task.reward_error in REWARD_ERRORS
        Thresholds(**variant.get("reward", {}))
        PPOConfig(**variant.get("ppo", {}))


@pytest.mark.parametrize(
    "name, sweep, sections",
    [
        ("sonar_learner_ablation", "sonar_ppo", {"ppo"}),
        ("fidelity_sonar_rl", "sonar_rl", {"agent", "schedule"}),
    ],
)
def test_the_sonar_ablations_vary_one_section_of_their_sweep(name, sweep, sections):
    """The sonar ablation files (their source run is not in the repository, so they are
    read as TOML): the reference is the sweep's own file, each other variant changes
    fields of one section, all of the sweep's fields."""
    from jaxloc.experiments import sonar_ppo, sonar_rl

    table = tomllib.loads((ablation.SWEEPS / f"{name}.toml").read_text())
    assert table["sweep"] == sweep and table["base"] == f"{sweep}.toml"
    assert table["variants"]["paper"] == {} and "common" not in table
    base = tomllib.loads((ablation.SWEEPS / table["base"]).read_text())
    experiment = {"sonar_ppo": sonar_ppo, "sonar_rl": sonar_rl}[sweep]
    for variant, overrides in table["variants"].items():
        assert set(overrides) <= sections, variant
        assert bool(overrides) == (variant != "paper"), variant
        merged = config.merge(base, overrides)
        merged.pop("quick")
        config.from_dict(experiment.Config, merged)  # an unknown field or a bad type raises


def test_the_sonar_fidelity_ablation_loads_and_each_variant_changes_one_value():
    from jaxloc.experiments import sonar

    for quick in (False, True):
        loaded = ablation.load(ablation.SWEEPS / "fidelity_sonar.toml", quick=quick)
        paper = loaded.variants["paper"][1]
        assert paper.grid == sonar.GridSection(horizons=(80,), hidden=(80,))
        assert paper.world == sonar.Config().world and paper.training == sonar.Config().training
        changed = {
            "distinct_corridors": dataclasses.replace(paper, world=sonar.WorldSection("distinct")),
            "abstraction_lr_0001": dataclasses.replace(
                paper, abstraction=dataclasses.replace(paper.abstraction, lr=0.001)
            ),
            "lookahead_1": dataclasses.replace(
                paper, control=dataclasses.replace(paper.control, lookahead=1)
            ),
        }
        assert {name: loaded.variants[name][1] for name in changed} == changed
    # Its Q-learning ablation reads each variant's networks, the quick ones with --quick.
    table = tomllib.loads((ablation.SWEEPS / "fidelity_sonar_floor_rl.toml").read_text())
    assert table["sweep"] == "sonar_rl"
    assert list(table["variants"]) == ["paper", "distinct_corridors"]
    for name, variant in table["variants"].items():
        assert variant == {"source": {"results": f"results/fidelity_sonar/{name}"}}
        quick_source = table["quick"]["variants"][name]["source"]["results"]
        assert quick_source == f"results/fidelity_sonar/quick/{name}"
