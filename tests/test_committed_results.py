"""The committed results are what the shipped sweep files make: each `results/NAME/` run is
complete, and its config.json is the configuration that its recorded command reads today
(so `--resume`, the figures and the RL sweeps that read it still accept it), and replacing
them does not mark the code as changed."""

import json
import shlex
import subprocess
from pathlib import Path

import pytest

from jaxloc import sweep
from jaxloc.experiments import EXPERIMENTS
from jaxloc.runtime import config, results

REPO = Path(__file__).resolve().parents[1]  # the repository whose results/ these are
RUNS = sorted(path.parent for path in (REPO / "results").glob("*/config.json"))


def test_the_headline_runs_are_all_here():
    names = {run.name for run in RUNS}
    assert {"grid_world", "grid_world_rl", "alternating", "sonar", "sonar_rl"} <= names


@pytest.mark.parametrize("run", RUNS, ids=lambda run: run.name)
def test_committed_run_matches_its_sweep_file(run):
    for name in results.RESULT_FILES:
        assert (run / name).is_file(), f"{run.name}: {name} is missing"
    command = shlex.split(json.loads((run / "provenance.json").read_text())["command"])
    assert command[:3] == ["python", "-m", "jaxloc.sweep"], command
    args = sweep.parse_args(command[3:])  # the CLI's own reading of the recorded command
    sweep_file = REPO / args.config if args.config else sweep.sweep_file(args)
    cfg = config.load(sweep_file, EXPERIMENTS[args.name].Config, quick=args.quick)
    assert config.matches(json.loads((run / "config.json").read_text()), cfg)


def test_replacing_results_leaves_the_commit_clean(tmp_path):
    def git(*args) -> str:
        return subprocess.run(
            ["git", *args], cwd=tmp_path, check=True, capture_output=True, text=True
        ).stdout.strip()

    git("init", "-q")
    (tmp_path / "results").mkdir()
    for name in ("code.py", "results/summary.json"):
        (tmp_path / name).write_text("1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    head = git("rev-parse", "HEAD")
    (tmp_path / "results" / "summary.json").unlink()  # what --force does
    assert results.git_commit(tmp_path) == head
    (tmp_path / "code.py").write_text("2\n")
    assert results.git_commit(tmp_path) == head + "-dirty"
    # An installed jaxloc below another checkout (in its virtual environment, say) names
    # no commit.
    (tmp_path / "venv").mkdir()
    assert results.git_commit(tmp_path / "venv") == "unknown"


@pytest.mark.skipif(not (REPO / ".git").exists(), reason="not a git checkout")
def test_this_checkout_names_its_commit():
    assert (
        results.git_commit(REPO).split("-")[0]
        == subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, check=True, capture_output=True, text=True
        ).stdout.strip()
    )
