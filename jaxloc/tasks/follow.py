""" "Follow the path you were taught" in the grid world, as a gymnax environment
(protocol §3's Q-learning task, for any learner).

The environment wraps the grid world and one trained anticipation network (fixed). Its
observation at step `t` is `(r_t, c_{t-1}, h_{t-1})`, everything known before the action
is chosen, as in `jaxloc.algorithms.rl`: the sensed colour, the last command (zero at the start) and
the network's context. The action `a_t` makes `x_t = (r_t, onehot(a_t))`; the network's
online error `e_t` on it, thresholded (`Thresholds`), is the reward, and `e_t >
end_above` terminates the episode. The step limit truncates it (180 steps). Networks are
those trained with `command_chosen = "before_sensing"`.

Nothing here knows the path except the reports: `info` carries `distance` (furthest path
index reached while the robot never left the one-cell band around the path; reached as
`GridWorldParams.progress` says),
`completed` (that index is the last), `moved` (cells moved), `following` and `error`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment

from jaxloc.envs import grid_world as gw
from jaxloc.models import elman
from jaxloc.tasks.anticipation import Expected, FollowTask, Thresholds, thresholded_reward


@struct.dataclass
class FollowState(environment.EnvState):
    """The robot, what the network carries from step to step, and the report counters."""

    pos: jax.Array  # [2] int32 (row, col)
    sensed: jax.Array  # [3] r_t, sensed on arrival at `pos`
    motor: jax.Array  # [4] c_{t-1}, zero at the start
    hidden: jax.Array  # [H] h_{t-1}, zero at the start
    preds: jax.Array  # [horizon, 7] P[t-1]
    expected: Expected  # the predictions of x_t, x_{t+1}, ... (the offline error's)
    error: jax.Array  # e_{t-1}, the last step's error
    following: jax.Array  # bool: never left the path's one-cell band
    distance: jax.Array  # int32: furthest path index reached while following
    moved: jax.Array  # int32: cells moved
    time: jax.Array  # int32: steps taken


@struct.dataclass(kw_only=True)
class FollowParams(environment.EnvParams):
    """One agent's task: its world, its network and the reward thresholds. All are
    pytree leaves, so agents with different worlds and networks (of one shape) batch
    with `jax.vmap`. `path` `[N, 2]` only measures distance and completion."""

    world: jax.Array  # [size, size, 3]
    start: jax.Array  # [2] int32
    net: elman.Params
    path: jax.Array  # [N, 2] int32
    thresholds: Thresholds = Thresholds()
    move_prob: float = 0.95
    sensor_noise: float = 0.05
    max_steps_in_episode: int = 180
    # The reports' progress rule (`GridWorldParams.progress`).
    progress: str = struct.field(pytree_node=False, default="band")


class GridFollow(FollowTask):
    """The grid world with an anticipation network's online error as reward.

    - Observation: `Box(0, 1, (7 + H,))`: `r_t [3]`, `c_{t-1} [4]`, `h_{t-1} [H]`.
    - Actions: `Discrete(4)`: UP, DOWN, LEFT, RIGHT.
    - Reward: `thresholded_reward(e_t)`; `e_0 = 0`, so the first step earns `good`.
    - Termination: `e_t > thresholds.end_above`. Truncation: `max_steps_in_episode`.

    `step_env` splits its key into `(key_move, key_sense)` like `grid_world.step`.
    `GridFollow(observe_hidden=False)` leaves `h_{t-1}` out of the observation (the
    ablation: does an agent use the network's localisation?);
    `GridFollow(reward_error="offline")` thresholds the offline error instead.
    """

    n_actions = gw.N_ACTIONS
    n_motor = gw.N_ACTIONS

    @staticmethod
    def params_for(world, net: elman.Params, path, start=None, **fields) -> FollowParams:
        """Parameters for `world [size, size, 3]`, a 7-input network `net` and `path
        [N, 2]` (the robot starts on `start`, by default the path's first cell); `fields`
        override the other `FollowParams` defaults."""
        world = jnp.asarray(world, jnp.float32)
        path = jnp.asarray(path, jnp.int32)
        if world.ndim != 3 or world.shape[0] != world.shape[1] or world.shape[2] != gw.N_SENSORS:
            raise ValueError(f"world must be [size, size, {gw.N_SENSORS}], got {world.shape}")
        if path.ndim != 2 or path.shape[1] != 2:
            raise ValueError(f"path must be [N, 2] cells, got {path.shape}")
        n_in, _, _ = elman.shapes(net)
        if n_in != gw.N_IN:
            raise ValueError(f"the network must read {gw.N_IN} values, it reads {n_in}")
        start = path[0] if start is None else jnp.asarray(start, jnp.int32)
        return FollowParams(world=world, start=start, net=net, path=path, **fields)

    @property
    def default_params(self) -> FollowParams:
        """A usable task, as gymnax clients expect: the default world (key 0), the original
        path and an untrained 10-step network of 80 hidden units (key 1). Real agents
        use a trained network (`params_for`)."""
        gp = gw.GridWorldParams()
        world = gw.make_world(jax.random.key(0), gp)
        net = elman.init_params(jax.random.key(1), gw.N_IN, 80, 10)
        return self.params_for(world, net, gw.make_paths(gp)["original"])

    @staticmethod
    def _grid(params: FollowParams) -> gw.GridWorldParams:
        return gw.GridWorldParams(
            size=params.world.shape[0], move_prob=params.move_prob, sensor_noise=params.sensor_noise
        )

    def reset_env(self, key: jax.Array, params: FollowParams):
        """Robot on `params.start`, zero command and context: `(obs, state)`."""
        _, n_hidden, horizon = elman.shapes(params.net)
        start = jnp.asarray(params.start, jnp.int32)
        sensed = gw.sense(key, params.world, start, self._grid(params))
        state = FollowState(
            pos=start,
            sensed=sensed,
            motor=jnp.zeros((gw.N_ACTIONS,), jnp.float32),
            hidden=jnp.zeros((n_hidden,), jnp.float32),
            preds=jnp.zeros((horizon, gw.N_IN), jnp.float32),
            expected=Expected.none(horizon, gw.N_IN),
            error=jnp.float32(0.0),
            following=jnp.bool_(True),
            distance=jnp.int32(0),
            moved=jnp.int32(0),
            time=jnp.int32(0),
        )
        return self._obs(state), state

    def step_env(self, key: jax.Array, state: FollowState, action, params: FollowParams):
        """The network judges `x_t = (r_t, a_t)`, then the robot moves and senses."""
        command = jax.nn.one_hot(action, gw.N_ACTIONS, dtype=jnp.float32)
        x_t = jnp.concatenate([state.sensed, command])
        hidden, preds, expected, error = self.judge(params.net, x_t, state)
        reward, ends = thresholded_reward(error, params.thresholds)

        key_move, key_sense = jax.random.split(key)
        gp = self._grid(params)
        pos = gw.move(key_move, state.pos, action, gp)
        sensed = gw.sense(key_sense, params.world, pos, gp)

        # The reports (protocol §3): the path is used here only.
        path = params.path
        near = jnp.max(jnp.abs(path - pos[None, :]), axis=-1) <= 1
        following = state.following & jnp.any(near)
        reached = near if params.progress == "band" else jnp.all(path == pos[None, :], axis=-1)
        here = jnp.max(jnp.where(reached, jnp.arange(path.shape[0]), -1))
        distance = jnp.where(following, jnp.maximum(state.distance, here), state.distance)
        moved = state.moved + jnp.any(pos != state.pos).astype(jnp.int32)

        state = FollowState(
            pos=pos,
            sensed=sensed,
            motor=command,
            hidden=hidden,
            preds=preds,
            expected=expected,
            error=error,
            following=following,
            distance=distance,
            moved=moved,
            time=state.time + 1,
        )
        info = {
            "error": error,
            "distance": distance,
            "completed": distance == path.shape[0] - 1,
            "moved": moved,
            "following": following,
        }
        obs = self._obs(state)
        obs, state = self._apply_transition_gradient_policy(obs, state)
        return obs, state, reward, ends, info

    @property
    def name(self) -> str:
        return "GridFollow-jaxloc"
