"""Grid world of the thesis "Implicit Robot Localization through Prediction" (protocol §3).

A square grid whose cells carry three smooth random colour values (R, G, B). A robot
moves one cell per step (UP, DOWN, LEFT, RIGHT); a move succeeds with probability
`move_prob`, otherwise the robot stays; moves off the grid are refused. It senses the
colour of its cell with Gaussian noise. A teacher drives it along fixed paths and its
sensorimotor log `x_t = (r_t, c_t)` (3 sensor + 4 command values) is what the
anticipation networks learn from.

The dynamics are pure functions, `reset(key, world, params)` and
`step(key, state, action, params)`, with `flax.struct` dataclasses. `GridWorld` wraps them
as a gymnax environment (`gymnax.environments.environment.Environment`, with
`GridEnvParams` and `GridEnvState`), so gymnax wrappers and rollout code run on it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from jaxloc.envs.robot import RobotEnvironment

N_SENSORS = 3
N_ACTIONS = 4
N_IN = N_SENSORS + N_ACTIONS
# UP, DOWN, LEFT, RIGHT as (row, col) displacements; row 0 is the top of the grid.
MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int32)
UP, DOWN, LEFT, RIGHT = range(4)

START = (1, 1)
# The original path's two shapes, as runs of (action, cells moved) from START; both have
# 150 cells and seven turns (eight straight runs). [ours]: the thesis shows its paths only
# as pictures. "spiral" (the default) turns right seven times, so each change of command
# comes twice (RIGHT to DOWN, DOWN to LEFT, ...). "varied_turns" makes seven different
# changes of command, four right turns and then three left ones; it is the first such path
# a random search found that stays inside the grid's border, never touches itself and
# shares no cell with "different". Its parallel legs run 3 cells apart, the spiral's 6 or
# more (the search found no such path as widely spaced). Both start with the 42 cells
# that "overlapping" follows.
ORIGINAL_PATHS: dict[str, tuple[tuple[int, int], ...]] = {
    "spiral": (
        (RIGHT, 29),
        (DOWN, 29),
        (LEFT, 25),
        (UP, 20),
        (RIGHT, 19),
        (DOWN, 14),
        (LEFT, 10),
        (UP, 3),
    ),
    "varied_turns": (
        (RIGHT, 29),
        (DOWN, 24),
        (LEFT, 22),
        (UP, 3),
        (RIGHT, 19),
        (UP, 11),
        (LEFT, 22),
        (DOWN, 19),
    ),
}
# The six paths with the spiral as "original". "overlapping" follows the original's
# first 42 cells, then leaves. "different" shares only the start cell and, from its second
# step on, keeps at least two cells away (from the spiral).
PATH_RUNS: dict[str, tuple[tuple[int, int], ...]] = {
    "original": ORIGINAL_PATHS["spiral"],
    "overlapping": ((RIGHT, 29), (DOWN, 12), (LEFT, 4), (DOWN, 15), (LEFT, 18)),
    "different": ((DOWN, 28), (RIGHT, 2), (UP, 21), (RIGHT, 18), (UP, 4), (LEFT, 14)),
    "cross": ((RIGHT, 15), (DOWN, 20), (RIGHT, 5)),
    "long_down": ((DOWN, 15), (RIGHT, 25), (DOWN, 10)),
    "comb": ((RIGHT, 8), (DOWN, 25), (RIGHT, 12)),
}


@struct.dataclass
class GridWorldParams:
    """World and robot parameters (protocol §3). Shape-defining fields are static."""

    size: int = struct.field(pytree_node=False, default=32)
    max_log_len: int = struct.field(pytree_node=False, default=200)
    blur_sigma: float = struct.field(pytree_node=False, default=2.0)
    move_prob: float = 0.95
    sensor_noise: float = 0.05
    # Which command `x_t` carries (protocol §3, "Order of sensing and acting"):
    # "before_sensing" [ours]: the command executed from cell `t`, chosen before cell `t`
    # is sensed; "after_sensing": the command that brought the robot to cell `t` (zero
    # at `t = 0`), so the command executed from `t` is the one predicted after sensing it.
    command_chosen: str = struct.field(pytree_node=False, default="before_sensing")
    # How the blurred colours are "adjusted so that all colors are still represented"
    # (protocol §3): "equalize" [ours: calibrated] maps each channel's values to their
    # ranks, so that [0, 1] is evenly covered; "stretch" maps each channel's range onto it.
    contrast: str = struct.field(pytree_node=False, default="equalize")
    # The original path's shape, a key of ORIGINAL_PATHS: "spiral" [ours].
    original_path: str = struct.field(pytree_node=False, default="spiral")
    # How far along the path a robot got, while it stays within one cell (Chebyshev) of
    # the path (protocol §3, "Progress along the path"): "band" counts the furthest path
    # index within one cell of the robot, so a robot beside the last cell completes (the
    # thesis' "stayed within one grid cell of the path all the way to the end");
    # "on_path" counts only the path cells the robot stood on.
    progress: str = struct.field(pytree_node=False, default="band")


COMMAND_CHOICES = ("before_sensing", "after_sensing")
CONTRASTS = ("stretch", "equalize")
PROGRESS_RULES = ("band", "on_path")


@struct.dataclass
class GridWorldState:
    world: jax.Array  # [size, size, 3]
    pos: jax.Array  # [2] int32 (row, col)


def _gaussian_kernel(sigma: float) -> np.ndarray:
    radius = max(1, int(np.ceil(3 * sigma)))
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (offsets / sigma) ** 2)
    return (kernel / kernel.sum()).astype(np.float32)


def _blur_axis(image: jax.Array, kernel: np.ndarray, axis: int) -> jax.Array:
    radius = len(kernel) // 2
    pad = [(0, 0)] * image.ndim
    pad[axis] = (radius, radius)
    padded = jnp.pad(image, pad, mode="reflect")
    n = image.shape[axis]
    return sum(w * jax.lax.slice_in_dim(padded, i, i + n, axis=axis) for i, w in enumerate(kernel))


def make_world(key: jax.Array, params: GridWorldParams) -> jax.Array:
    """Random smooth colour image `[size, size, 3]`, each channel equalised (or, with
    `contrast="stretch"`, stretched) to [0, 1].

    [ours] Uniform noise blurred by a Gaussian of `blur_sigma` cells, reflected at the
    edges."""
    if params.contrast not in CONTRASTS:
        raise ValueError(f"contrast must be one of {CONTRASTS}, got {params.contrast!r}")
    noise = jax.random.uniform(key, (params.size, params.size, N_SENSORS))
    kernel = _gaussian_kernel(params.blur_sigma)
    smooth = _blur_axis(_blur_axis(noise, kernel, 0), kernel, 1)
    if params.contrast == "equalize":
        flat = smooth.reshape(-1, N_SENSORS)
        ranks = jnp.argsort(jnp.argsort(flat, axis=0), axis=0)
        return (ranks / (flat.shape[0] - 1)).astype(jnp.float32).reshape(smooth.shape)
    low = smooth.min(axis=(0, 1))[None, None, :]
    high = smooth.max(axis=(0, 1))[None, None, :]
    return (smooth - low) / (high - low)


def path_from_runs(runs, start=START) -> np.ndarray:
    """Cells `[N, 2]` (row, col) visited by following `runs` of (action, length)."""
    cells = [np.array(start, dtype=np.int32)]
    for action, length in runs:
        for _ in range(length):
            cells.append(cells[-1] + MOVES[action])
    return np.stack(cells)


def make_paths(params: GridWorldParams) -> dict[str, np.ndarray]:
    """The six paths as `[N, 2]` int32 cell arrays, the original of the shape that
    `params.original_path` names; checks they fit the grid."""
    if params.original_path not in ORIGINAL_PATHS:
        raise ValueError(
            f"original_path must be one of {tuple(ORIGINAL_PATHS)}, got {params.original_path!r}"
        )
    runs_of = {**PATH_RUNS, "original": ORIGINAL_PATHS[params.original_path]}
    paths = {name: path_from_runs(runs) for name, runs in runs_of.items()}
    for name, cells in paths.items():
        if cells.min() < 0 or cells.max() >= params.size:
            raise ValueError(f"path {name!r} leaves a {params.size}x{params.size} grid")
    return paths


def sense(key: jax.Array, world: jax.Array, pos: jax.Array, params: GridWorldParams):
    """Noisy colour `[3]` of the cell at `pos`, clipped to [0, 1]. [ours] Noisy readings
    are clipped to [0, 1], where protocol §1 keeps every value."""
    draw = jax.random.normal(key, (N_SENSORS,))
    return jnp.clip(world[pos[0], pos[1]] + params.sensor_noise * draw, 0.0, 1.0)


def move(key: jax.Array, pos: jax.Array, action: jax.Array, params: GridWorldParams):
    """Attempt `action`; succeeds with `move_prob`, refused if it would leave the grid."""
    target = pos + jnp.asarray(MOVES)[action]
    inside = jnp.all((target >= 0) & (target < params.size))
    return jnp.where(inside & (jax.random.uniform(key) < params.move_prob), target, pos)


def reset(key: jax.Array, world: jax.Array, params: GridWorldParams, start=START):
    """Robot at `start`; returns `(observation [3], state)`."""
    state = GridWorldState(world=world, pos=jnp.asarray(start, dtype=jnp.int32))
    return sense(key, world, state.pos, params), state


def step(key: jax.Array, state: GridWorldState, action: jax.Array, params: GridWorldParams):
    """Gymnax-style step: `(observation, state, reward, done, info)`; reward is always 0
    because the task reward (from prediction error) belongs to the learner, not the world."""
    key_move, key_sense = jax.random.split(key)
    pos = move(key_move, state.pos, action, params)
    state = state.replace(pos=pos)
    obs = sense(key_sense, state.world, pos, params)
    return obs, state, jnp.float32(0.0), jnp.bool_(False), {}


def direction(pos: jax.Array, target: jax.Array) -> jax.Array:
    """Action that moves from `pos` toward the neighbouring cell `target`."""
    delta = target - pos
    return jnp.argmax(jnp.all(jnp.asarray(MOVES) == delta[None, :], axis=-1))


def teacher_log(
    key: jax.Array,
    world: jax.Array,
    path: jax.Array,
    params: GridWorldParams,
    with_index: bool = False,
):
    """Teacher traversal of `path` `[N, 2]`: returns `(x [max_log_len, 7], length)`, and
    with `with_index` also the path index of the robot's cell at every step (`[max_log_len]`,
    int32, -1 past `length`).

    At each step the teacher commands the move toward the next path cell, repeating it
    after a failed move. The last recorded step is the arrival at the final cell. With
    `command_chosen="before_sensing"` row `t` carries the command executed from it, and the
    last row's command part is zero (no command is executed after it) [ours]; with
    "after_sensing" row `t` carries the command executed before it, zero in row 0. Rows
    past `length` are zero. A log that would not fit is cut at `max_log_len`.
    """
    if params.command_chosen not in COMMAND_CHOICES:
        raise ValueError(f"command_chosen must be one of {COMMAND_CHOICES}")
    after_sensing = params.command_chosen == "after_sensing"
    path = jnp.asarray(path, dtype=jnp.int32)
    last = path.shape[0] - 1

    def body(carry, key_t):
        pos, index, done, previous = carry
        key_sense, key_move = jax.random.split(key_t)
        arrived = index == last
        target = path[jnp.minimum(index + 1, last)]
        action = direction(pos, target)
        command = jnp.where(arrived, 0.0, jax.nn.one_hot(action, N_ACTIONS))
        logged = previous if after_sensing else command
        x_t = jnp.concatenate([sense(key_sense, world, pos, params), logged])
        x_t = jnp.where(done, 0.0, x_t)
        new_pos = move(key_move, pos, action, params)
        at = jnp.where(done, -1, index)
        index = jnp.where(jnp.all(new_pos == target) & ~arrived, index + 1, index)
        return (new_pos, index, done | arrived, command), (x_t, ~done, at)

    keys = jax.random.split(key, params.max_log_len)
    init = (path[0], jnp.int32(0), jnp.bool_(False), jnp.zeros(N_ACTIONS, jnp.float32))
    _, (x, recorded, at) = jax.lax.scan(body, init, keys)
    length = recorded.sum().astype(jnp.int32)
    return (x, length, at) if with_index else (x, length)


# --------------------------------------------------------------------------------------
# gymnax environment
# --------------------------------------------------------------------------------------

_GRID_DEFAULTS = GridWorldParams()


@struct.dataclass
class GridEnvState(environment.EnvState):
    """State of `GridWorld`: the robot's cell and the steps taken in the episode."""

    pos: jax.Array  # [2] int32 (row, col)
    time: jax.Array  # int32


@struct.dataclass(kw_only=True)
class GridEnvParams(environment.EnvParams):
    """Parameters of `GridWorld`. The grid size is the (static) shape of `world`.

    `max_steps_in_episode` defaults to 180, the step limit of protocol §3's control
    attempts and Q-learning episodes. Build them with `GridWorld.params_for`.
    """

    world: jax.Array  # [size, size, 3]
    start: jax.Array  # [2] int32 (row, col)
    move_prob: float = _GRID_DEFAULTS.move_prob
    sensor_noise: float = _GRID_DEFAULTS.sensor_noise
    max_steps_in_episode: int = 180


class GridWorld(RobotEnvironment):
    """The grid world of protocol §3 as a gymnax environment.

    - Observation: `Box(0, 1, (3,))`, the noisy colour of the robot's cell (`sense`).
    - Actions: `Discrete(4)`: UP, DOWN, LEFT, RIGHT (`move`).
    - Reward: always 0; the task reward (from prediction error) belongs to the learner.
    - Termination: never. Truncation: after `params.max_steps_in_episode` steps, when
      gymnax's `step` puts the robot back on `params.start`.

    `step_env` is `transition` (the move) then `observe` (the sensing), the module's
    `move` and `sense`: `Environment.step` splits its key into `(key_step, key_reset)`, and
    `step_env` splits `key_step` into `(key_move, key_sense)`, as the module's `step`
    does. `motor` gives the motor part of an anticipation network's input, so the
    algorithms of `jaxloc.algorithms` drive any of these environments alike.

    `default_params` holds the world `make_world(jax.random.key(world_seed),
    world_params)`, the robot parameters of `world_params` and the start cell START;
    `params_for(world, ...)` builds the parameters for any other world (such as a seed's
    own). Parameters are pytrees, so they can be batched with `jax.vmap` (one world per
    environment).

    Args:
        world_params: Size, blur and robot parameters of the default world
            (`GridWorldParams()` when None).
        world_seed: Seed of the default world.
    """

    def __init__(self, world_params: GridWorldParams | None = None, world_seed: int = 0):
        super().__init__()
        self.world_params = GridWorldParams() if world_params is None else world_params
        self.world_seed = world_seed

    @staticmethod
    def params_for(world: jax.Array, start=START, **fields) -> GridEnvParams:
        """Parameters for the colour image `world` `[size, size, 3]` with the robot
        starting on `start` (row, col); `fields` override the other `GridEnvParams`
        defaults (`move_prob`, `sensor_noise`, `max_steps_in_episode`)."""
        world = jnp.asarray(world, jnp.float32)
        if world.ndim != 3 or world.shape[0] != world.shape[1] or world.shape[2] != N_SENSORS:
            raise ValueError(f"world must be [size, size, {N_SENSORS}], got {world.shape}")
        return GridEnvParams(world=world, start=jnp.asarray(start, jnp.int32), **fields)

    @property
    def default_params(self) -> GridEnvParams:
        """The world drawn from `world_seed`, robot parameters from `world_params`."""
        with jax.ensure_compile_time_eval():  # a concrete world, also inside a trace
            world = make_world(jax.random.key(self.world_seed), self.world_params)
        return self.params_for(
            world,
            move_prob=self.world_params.move_prob,
            sensor_noise=self.world_params.sensor_noise,
        )

    def grid_params(self, params: GridEnvParams) -> GridWorldParams:
        """The `GridWorldParams` that the module's functions get for `params`."""
        return self.world_params.replace(
            size=params.world.shape[0],
            move_prob=params.move_prob,
            sensor_noise=params.sensor_noise,
        )

    def transition(self, key: jax.Array, state: GridEnvState, action, params: GridEnvParams):
        """The move of `step_env` without the sensing after it: `(state, info)`."""
        pos = move(key, state.pos, action, self.grid_params(params))
        return GridEnvState(pos=pos, time=state.time + 1), {}

    def motor(self, state: GridEnvState, action, params: GridEnvParams) -> jax.Array:
        """The motor part `[4]` of the network's input for `action`: its one-hot code."""
        del state, params
        return jax.nn.one_hot(action, N_ACTIONS)

    def reset_env(self, key: jax.Array, params: GridEnvParams):
        """Robot on `params.start` (the module's `reset`): `(obs, state)`."""
        obs, world_state = reset(key, params.world, self.grid_params(params), params.start)
        return obs, GridEnvState(pos=world_state.pos, time=jnp.int32(0))

    def observe(self, key: jax.Array, state: GridEnvState, action, params: GridEnvParams):
        """The noisy colour `[3]` of the robot's cell, sensed with `key` (`sense`)."""
        del action
        return sense(key, params.world, state.pos, self.grid_params(params))

    def get_obs(self, state: GridEnvState, params: GridEnvParams | None = None, key=None):
        """Legacy gymnax hook: `observe` without an action. The sensor is noisy, so it
        needs `key`."""
        if key is None:
            raise ValueError("GridWorld senses with noise: get_obs needs a key")
        return self.observe(key, state, None, self.default_params if params is None else params)

    def is_terminated(self, state: GridEnvState, params: GridEnvParams) -> jax.Array:
        """Never: episodes end only by the step limit."""
        del state, params
        return jnp.bool_(False)

    @property
    def name(self) -> str:
        return "GridWorld-jaxloc"

    @property
    def num_actions(self) -> int:
        return N_ACTIONS

    def action_space(self, params: GridEnvParams | None = None) -> spaces.Discrete:
        """UP, DOWN, LEFT, RIGHT."""
        del params
        return spaces.Discrete(N_ACTIONS)

    def observation_space(self, params: GridEnvParams | None = None) -> spaces.Box:
        """The sensed colour, three values in [0, 1]."""
        del params
        return spaces.Box(0.0, 1.0, (N_SENSORS,), jnp.float32)

    def state_space(self, params: GridEnvParams) -> spaces.Dict:
        """The robot's cell and the step count."""
        size = params.world.shape[0]
        return spaces.Dict(
            {
                "pos": spaces.Box(0, size - 1, (2,), jnp.int32),
                "time": spaces.Discrete(int(params.max_steps_in_episode) + 1),
            }
        )
