"""Bad input: exit code 2, one line naming the problem, nothing written or overwritten."""

import os
from pathlib import Path

import pytest
from sweep_helpers import TINY_GRID_WORLD

from jaxloc import sweep

SWEEPS = sweep.SWEEPS


def edit(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


# (id, edited sweep file or None for the tiny one, extra CLI args, words the message names)
CASES = [
    ("unknown-sweep", None, ["--name", "nonesuch"], "unknown sweep 'nonesuch'"),
    ("bad-strategy", None, ["--strategy", "turbo"], "unknown batch strategy 'turbo'"),
    ("resume-and-force", None, ["--resume", "--force"], "exclude each other"),
    ("resume-nothing", None, ["--resume"], "holds no checkpointed run"),
    ("missing-file", None, ["--config", "/nonexistent/sweep.toml"], "does not exist"),
    ("folder-as-file", None, ["--config", "/"], "sweep file / is a folder"),
    (
        "another-sweeps-file",
        None,
        ["--config", str(SWEEPS / "sonar.toml")],
        "unknown key 'abstraction' in the top level",
    ),
    ("unknown-option", None, ["--fast"], "unrecognized arguments: --fast"),
    ("unknown-key", ("seeds = 2", "seeds = 2\nseedz = 3"), [], "unknown key 'seedz' in [sweep]"),
    ("unknown-section", ("[grid]", "[gird]\n[grid]"), [], "unknown key 'gird'"),
    (
        "unknown-quick-key",
        ("[quick.sweep]\n", "[quick.sweep]\nwarp = 1\n"),
        [],
        "unknown key 'warp' in [quick.sweep]",
    ),
    ("wrong-type", ("seeds = 2", 'seeds = "two"'), [], "sweep.seeds must be int"),
    ("float-for-int", ("seeds = 2", "seeds = 2.5"), [], "sweep.seeds must be int"),
    ("zero-seeds", ("seeds = 2", "seeds = 0"), [], "sweep.seeds must be > 0"),
    ("zero-hidden", ("hidden = [3, 5]", "hidden = [0, 5]"), [], "grid.hidden must all be > 0"),
    ("empty-hidden", ("hidden = [3, 5]", "hidden = []"), [], "grid.hidden must be a non-empty"),
    ("duplicate-horizon", ("horizons = [1, 3]", "horizons = [3, 3]"), [], "duplicates"),
    (
        "horizon-too-long",
        ("horizons = [1, 3]", "horizons = [1, 79]"),
        [],
        "longer than the shortest logs (the overlapping path: 79 cells)",
    ),
    (
        "zero-train-logs",
        ("train_logs = [1, 2]", "train_logs = [0, 2]"),
        [],
        "grid.train_logs must all be > 0",
    ),
    (
        "chunk-not-multiple",
        ("chunk_passes = 20", "chunk_passes = 15"),
        [],
        "must be a multiple of sweep.eval_every",
    ),
    (
        "passes-not-multiple",
        ("passes = 40", "passes = 50"),
        [],
        "must be a multiple of sweep.chunk_passes",
    ),
    ("negative-lr", ("lr = 0.01", "lr = -0.01"), [], "training.lr must be > 0"),
    ("momentum-one", ("momentum = 0.5", "momentum = 1.5"), [], "training.momentum"),
    (
        "lookahead",
        ("control_max_steps = 40", "control_max_steps = 40\ncontrol_lookahead = 2"),
        [],
        "eval.control_lookahead (2) exceeds the smallest horizon (1)",
    ),
    ("tiny-world", ("[eval]", "[world]\nsize = 8\n[eval]"), [], "leaves a 8x8 grid"),
    (
        "short-logs",
        ("[eval]", "[world]\nmax_log_len = 100\n[eval]"),
        [],
        "world.max_log_len (100) is shorter than the original path",
    ),
    (
        "cut-logs",
        ("[eval]", "[world]\nmax_log_len = 152\n[eval]"),
        [],
        "world.max_log_len (152) cuts",
    ),
    (
        "quick-without-profile",
        ("[quick.sweep]\npasses = 20", ""),
        ["--quick"],
        "has no [quick] profile",
    ),
    ("padded-chunk-not-dividing", None, ["--strategy", "chunk3+1"], "chunks of 3 do not divide"),
    ("bad-toml", ("seeds = 2", "seeds = = 2"), [], "is not valid TOML"),
    ("infinite-float", ("lr = 0.01", "lr = inf"), [], "training.lr must be a finite number"),
    (
        "nan-float",
        ("[eval]", "[world]\nblur_sigma = nan\n[eval]"),
        [],
        "world.blur_sigma must be a finite number",
    ),
    (
        "huge-seed",
        ("root_seed = 3", "root_seed = 99999999999999999999"),
        [],
        "sweep.root_seed must fit in 32 bits",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_and_writes_nothing(case, tmp_path, capsys):
    _, change, extra, words = case
    text = TINY_GRID_WORLD if change is None else edit(TINY_GRID_WORLD, *change)
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    name = "grid_world"
    if "--name" in extra:
        name = extra[extra.index("--name") + 1]
        extra = []
    args = [name, "--config", str(cfg), "--out", str(out), *extra]
    if "--config" in extra:  # the case names its own file
        args = [name, "--out", str(out), *extra]
    assert sweep.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: ") and words in err, err
    assert not out.exists()


def test_existing_results_are_never_overwritten(tmp_path, capsys):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(TINY_GRID_WORLD)
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("precious")
    assert sweep.main(["grid_world", "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already holds results (summary.json)" in err and "--resume" in err
    assert (out / "summary.json").read_text() == "precious"
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_out_below_a_file_is_refused(tmp_path, capsys):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(TINY_GRID_WORLD)
    (tmp_path / "file").write_text("precious")
    assert (
        sweep.main(["grid_world", "--config", str(cfg), "--out", str(tmp_path / "file" / "out")])
        == 2
    )
    assert "file is a file, not a folder" in capsys.readouterr().err
    assert (tmp_path / "file").read_text() == "precious"


def resume_over(tmp_path, config_json: str) -> int:
    """`--resume` of the tiny sweep into a folder with checkpoints and `config_json`."""
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(TINY_GRID_WORLD)
    out = tmp_path / "out"
    (out / "checkpoints").mkdir(parents=True)
    (out / "config.json").write_text(config_json)
    return sweep.main(["grid_world", "--config", str(cfg), "--out", str(out), "--resume"])


def test_resume_with_another_configuration_is_refused(tmp_path, capsys):
    assert resume_over(tmp_path, '{"sweep": {}}') == 2
    assert "configuration differs" in capsys.readouterr().err
    assert (tmp_path / "out" / "config.json").read_text() == '{"sweep": {}}'


def test_a_sweep_file_that_is_not_utf8_is_refused(tmp_path, capsys):
    cfg = tmp_path / "sweep.toml"
    cfg.write_bytes(TINY_GRID_WORLD.encode() + b"# \xff\xfe\n")
    out = tmp_path / "out"
    assert sweep.main(["grid_world", "--config", str(cfg), "--out", str(out)]) == 2
    assert "is not valid TOML" in capsys.readouterr().err and not out.exists()


def test_resume_with_an_unreadable_config_json_is_refused(tmp_path, capsys):
    assert resume_over(tmp_path, '{"sweep": ') == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "config.json is unreadable" in err, err
    assert (tmp_path / "out" / "config.json").read_text() == '{"sweep": '


def test_a_sweep_file_given_with_config_writes_to_its_own_folder(tmp_path, monkeypatch):
    """`--config sweeps/sonar_reduced.toml` must not write into (or `--force` away) the
    paper run in `results/sonar`; the default folders are below the current folder."""
    cfg = tmp_path / "my_sweep.toml"
    cfg.write_text(TINY_GRID_WORLD)
    here = tmp_path / "elsewhere"
    here.mkdir()
    monkeypatch.chdir(here)
    # `--force` so that resolve (which writes and deletes nothing) ignores runs already there.
    for extra, folder in (([], "my_sweep"), (["--quick"], "my_sweep/quick")):
        args = sweep.parse_args(["grid_world", "--config", str(cfg), "--force", *extra])
        assert sweep.resolve(args)[2] == (here / "results" / folder).resolve()
    _, _, out = sweep.resolve(sweep.parse_args(["grid_world", "--quick", "--force"]))
    assert out == (here / "results" / "grid_world" / "quick").resolve()
    assert not (here / "results").exists()


def test_a_profile_is_named_not_pathed(tmp_path, monkeypatch, capsys):
    """`sonar --profile reduced` reads the shipped sonar_reduced.toml and writes
    results/sonar_reduced, wherever it runs; an unknown profile names the known ones."""
    monkeypatch.chdir(tmp_path)
    args = sweep.parse_args(["sonar", "--profile", "reduced", "--force"])
    assert sweep.sweep_file(args) == sweep.SWEEPS / "sonar_reduced.toml"
    assert sweep.resolve(args)[2] == (tmp_path / "results" / "sonar_reduced").resolve()
    assert sweep.profiles("sonar") == ["reduced"] and sweep.profiles("grid_world") == []
    assert sweep.main(["sonar", "--profile", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: sweep sonar has no profile 'nope' (known: reduced)", err
    assert not (tmp_path / "results").exists()


def test_the_longest_horizon_the_logs_allow_is_accepted(tmp_path):
    # The overlapping path (79 cells) is the shortest one the sweep logs; shorter paths
    # are only pictured.
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(edit(TINY_GRID_WORLD, "horizons = [1, 3]", "horizons = [1, 78]"))
    sweep.resolve(
        sweep.parse_args(["grid_world", "--config", str(cfg), "--out", str(tmp_path / "out")])
    )
    assert not (tmp_path / "out").exists()


def test_the_sweep_files_ship_in_the_package():
    import jaxloc
    from jaxloc.experiments import EXPERIMENTS

    assert sweep.SWEEPS == Path(jaxloc.__file__).resolve().parent / "sweeps"
    for name in EXPERIMENTS:
        assert (sweep.SWEEPS / f"{name}.toml").is_file(), name
    # `sweeps/` of the repository is a relative link to them (documented commands use it).
    link = Path(__file__).resolve().parents[1] / "sweeps"
    assert link.is_symlink() and Path(os.readlink(link)) == Path("jaxloc/sweeps")


def test_a_sweep_file_named_as_a_sweep_is_shown_as_the_command_to_run(capsys, monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # in the repository
    assert sweep.main(["sonar_reduced"]) == 2
    err = capsys.readouterr().err
    assert "python -m jaxloc.sweep sonar --config sweeps/sonar_reduced.toml" in err, err


def test_an_ablation_file_named_as_a_sweep_is_shown_as_the_ablation_to_run(capsys):
    assert sweep.main(["fidelity"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown sweep 'fidelity'"), err
    assert err.rstrip().endswith("is an ablation file: python -m jaxloc.ablation fidelity"), err


def test_elsewhere_a_shipped_sweep_file_is_shown_in_full(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert sweep.main(["sonar_reduced"]) == 2
    err = capsys.readouterr().err
    shipped = sweep.SWEEPS / "sonar_reduced.toml"
    assert f"python -m jaxloc.sweep sonar --config {shipped}" in err, err
    assert not (tmp_path / "results").exists()


def test_a_relative_source_run_is_read_from_the_current_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert sweep.main(["grid_world_rl", "--quick"]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "results" / "grid_world" / "quick") in err, err
    assert "make it with: python -m jaxloc.sweep grid_world --quick" in err, err
    assert not (tmp_path / "results").exists()
