"""`python -m jaxloc.route_errors`: its parts of the online error add up to the sonar
run's own per-step errors, it splits each drive where it leaves the training drive, and
it refuses bad input."""

import json

import numpy as np

from jaxloc import route_errors


def test_the_parting_step_is_the_first_pose_away_from_the_training_drive():
    training = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0]])
    drive = np.array([[0.0, 0.1], [1.0, 0.2], [2.0, 0.2], [3.0, 0.0], [4.0, 0.0], [9.0, 9.0]])
    assert route_errors.parting_step(drive, 6, training, 0.5) == 3
    assert route_errors.parting_step(drive, 3, training, 0.5) == 3  # never within the length
    assert route_errors.parting_step(drive, 6, training, 1.5) == 4


def test_the_parts_add_up_to_the_runs_online_errors(tiny_sonar_run, tmp_path, capsys):
    out = tmp_path / "errors"
    argv = ["--source", str(tiny_sonar_run), "--out", str(out)]
    assert route_errors.main(argv) == 0
    saved = json.loads((out / "errors.json").read_text())
    assert saved["network"] == {"horizon": 4, "hidden": 5}
    with np.load(tiny_sonar_run / "control.npz") as run, np.load(out / "steps.npz") as f:
        for r in route_errors.ROUTES:
            terms = f[f"terms_{r}"]
            assert terms.shape[0] == 2 and terms.shape[2] == len(route_errors.PARTS)
            np.testing.assert_allclose(terms.sum(axis=2), run[f"online_{r}"], rtol=1e-4, atol=1e-6)
            for i, network in enumerate(saved["networks"]):
                split = network[r]
                both = split["shared"]["total"] + split["after"]["total"]
                assert np.isclose(both, split["all"]["total"])
                np.testing.assert_allclose(split["all"]["total"], terms[i].sum(), rtol=1e-5)
    assert saved["parting"]["training"] == saved["lengths"]["training"]
    assert (out / "errors.md").is_file() and (out / "figures" / "route_errors.png").is_file()

    capsys.readouterr()
    assert route_errors.main(argv) == 2
    assert "use --force" in capsys.readouterr().err
    assert route_errors.main([*argv, "--force", "--apart", "-1"]) == 2
    assert "--apart must be > 0" in capsys.readouterr().err
    assert route_errors.main(["--source", str(tmp_path / "none")]) == 2
    assert "no sonar run" in capsys.readouterr().err
