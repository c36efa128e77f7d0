"""A trivial instance of the path-following task: a straight path on a bright row of an
otherwise dark grid, and a stub network that always predicts "bright, RIGHT"."""

import jax.numpy as jnp
import numpy as np

from jaxloc.envs import grid_world as gw
from jaxloc.tasks.follow import GridFollow

STRAIGHT_CELLS = 8  # the path: START and 8 cells to its right


def stub_network(n_hidden: int = 2) -> dict:
    """A 1-step network whose hidden layer is constant (0.5) and whose prediction is
    sigmoid(+-10): sensors (1, 1, 1), command RIGHT. Its online error is about 0 while the
    robot moves RIGHT along the bright row; any other command errs by about 2, a dark cell
    by about 3, and either ends the episode."""
    logits = np.array([10, 10, 10, -10, -10, -10, 10], np.float32)
    return {
        "w_in": jnp.zeros((gw.N_IN, n_hidden)),
        "w_ctx": jnp.zeros((n_hidden, n_hidden)),
        "b_hidden": jnp.zeros((n_hidden,)),
        "w_out": jnp.zeros((n_hidden, gw.N_IN)),
        "b_out": jnp.asarray(logits),
    }


def straight_params(size: int = 16, max_steps: int = 16, **fields):
    """`GridFollow` parameters of the trivial instance."""
    world = np.zeros((size, size, 3), np.float32)
    world[gw.START[0]] = 1.0
    path = gw.path_from_runs(((gw.RIGHT, STRAIGHT_CELLS),))
    return GridFollow.params_for(
        world, stub_network(), path, max_steps_in_episode=max_steps, **fields
    )
