"""The README's library examples run as written, in order, in one namespace (the later
blocks use names the first defines), and give the shapes their comments state. Each test
reads the names as they were after its own block."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


@pytest.fixture(scope="module")
def after_block():
    """The namespace after each block, in order."""
    blocks = python_blocks()
    assert len(blocks) == 4, "the README's library examples changed: update this test"
    ns: dict = {}
    snapshots = []
    for block in blocks:
        exec(compile(block, str(README), "exec"), ns)
        snapshots.append(dict(ns))
    return snapshots


def test_the_grid_world_example(after_block):
    ns = after_block[0]
    steps = ns["x"].shape[0]
    assert ns["world"].shape == (32, 32, 3) and len(ns["paths"]) == 6
    assert ns["preds"].shape == (steps, 10, 7) and ns["hidden"].shape == (steps, 40)
    assert ns["e_offline"].shape == ns["e_online"].shape == (steps,)
    assert np.isfinite(np.asarray(ns["loss"]))


def test_the_recognition_example(after_block):
    ns = after_block[0]
    winner, length = np.asarray(ns["winner"]), int(ns["length"])
    assert winner.shape == (ns["x"].shape[0],)
    assert set(np.unique(winner[:length])) <= {0, 1} and (winner[length:] == -1).all()
    assert int(ns["now"]) == winner[length - 1] and int(ns["state"].step) == length


def test_the_sonar_example(after_block):
    ns = after_block[1]
    assert ns["walls"].shape == (64, 4) and ns["ranges"].shape == (16,)
    assert ns["readings"].shape[1] == 16 and int(ns["length"]) <= ns["readings"].shape[0]


def test_the_gymnax_and_learner_examples(after_block):
    assert after_block[2]["obs"].shape == (3,) and after_block[2]["reward"].shape == ()
    ns = after_block[3]
    greedy = {k: np.asarray(v) for k, v in ns["greedy"].items()}
    assert all(v.shape == (100,) for v in greedy.values())
    assert (greedy["steps"] >= 1).all() and (greedy["steps"] <= 180).all()
