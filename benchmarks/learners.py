"""PPO and DQN throughput on the grid-world path-following task, and what a step costs.

    python benchmarks/learners.py            # -> results/benchmarks/learners.{json,md}
    python benchmarks/learners.py --smoke    # seconds, into a temporary folder

`--agents` agents (270, the 10-step grid networks of the paper sweep), each in its own
world with its own anticipation network of the paper's shape (80 hidden units, 10 steps;
freshly initialised: a step costs the same whatever the weights), train in one jitted
program: `jax.vmap(make_train(config, GridFollow()))` over agents, sharded over the two
CPU devices (one per core) as a sweep shards them. Environment steps per
second = agents x the config's `env_steps` / the best of `--repeats` timed runs (each
waited for, after one untimed run; compile time apart).

The step cost is taken apart with programs of the same number of environment steps,
`lax.scan` over steps of all agents x environments with actions drawn beforehand:

* world: `grid_world.GridWorld.step` (move, sense, auto-reset) alone;
* task: `GridFollow.step`, the world plus the anticipation network's step, its online
  error and the reward;
* PPO, DQN: the whole learner (policy, collection, updates) with the settings of
  `grid_world_ppo.toml` and `grid_world_dqn.toml`, for 2 PPO updates (2 x 16 x 128
  steps) and 256 DQN iterations (x 16 environments).

What bounds PPO: its dense layers' floating-point operations per environment step,
counted from the shapes (`ppo_step_flops`), set beside two measured matmul rates of the
machine, each sharded over the devices like the learners and run as a chain of products
in one loop: one large square matmul per device (near the machine's peak), and the
learners' own shape, one `[minibatch, 64] @ [64, 64]` per agent. The ceiling is the rate
a PPO step could reach if all its dense work ran at the learners'-shape matmul rate.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import common  # before jax: it forces the CPU device count

common.force_cpu_devices(2)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

from jaxloc.envs import grid_world as gw  # noqa: E402
from jaxloc.experiments import grid_world_dqn, grid_world_ppo  # noqa: E402
from jaxloc.learners import dqn, ppo  # noqa: E402
from jaxloc.models import elman  # noqa: E402
from jaxloc.runtime import config  # noqa: E402
from jaxloc.runtime.cli import SWEEPS  # noqa: E402
from jaxloc.tasks.follow import GridFollow  # noqa: E402

DEFAULTS = {"agents": 270, "hidden": 80, "horizon": 10, "repeats": 3}
SMOKE = {"agents": 4, "hidden": 8, "horizon": 2, "repeats": 1}
# The sweeps' learner settings, run for about 1.1 M environment steps per program.
SWEEP_PPO = config.load(SWEEPS / "grid_world_ppo.toml", grid_world_ppo.Config).ppo
SWEEP_DQN = config.load(SWEEPS / "grid_world_dqn.toml", grid_world_dqn.Config).dqn
PPO_CONFIG = dataclasses.replace(SWEEP_PPO, num_updates=2)
DQN_CONFIG = dataclasses.replace(SWEEP_DQN, num_iterations=256)
PPO_SMOKE = ppo.PPOConfig(num_envs=4, num_steps=8, num_updates=2, num_minibatches=2)
DQN_SMOKE = dqn.DQNConfig(num_envs=4, num_iterations=16, learning_starts=8, batch_size=8)


def task_params(agents: int, hidden: int, horizon: int):
    """One `FollowParams` per agent, stacked: the world of seed i, a network from seed i."""
    gp = gw.GridWorldParams()
    path = gw.make_paths(gp)["original"]

    def one(i):
        key_world, key_net = jax.random.split(jax.random.key(i))
        world = gw.make_world(key_world, gp)
        net = elman.init_params(key_net, gw.N_IN, hidden, horizon)
        return GridFollow.params_for(world, net, path)

    return jax.vmap(one)(jnp.arange(agents))


def stepping(env, n_envs: int, steps: int):
    """`run(key, params)`: `steps` steps of `n_envs` environments per agent with random
    actions drawn beforehand, vmapped over agents; returns the summed rewards and
    observations (so that no step's work can be left out of the compiled program)."""

    def one_agent(key, params):
        key_reset, key_actions, key_steps = jax.random.split(key, 3)
        _, state = jax.vmap(env.reset, (0, None))(jax.random.split(key_reset, n_envs), params)
        actions = jax.random.randint(key_actions, (steps, n_envs), 0, gw.N_ACTIONS)
        step = jax.vmap(env.step, (0, 0, 0, None))

        def body(carry, inputs):
            state, total = carry
            key, action = inputs
            obs, state, reward, *_ = step(jax.random.split(key, n_envs), state, action, params)
            return (state, total + jnp.sum(reward) + jnp.sum(obs)), None

        keys = jax.random.split(key_steps, steps)
        return jax.lax.scan(body, (state, jnp.float32(0.0)), (keys, actions))[0][1]

    return jax.vmap(one_agent)


def dense_flops(sizes) -> int:
    """Floating-point operations (2 per multiply-add) of one row through dense layers
    `sizes[0] -> ... -> sizes[-1]`."""
    return 2 * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def ppo_step_flops(config: ppo.PPOConfig, hidden: int, horizon: int) -> dict:
    """Dense-layer operations per environment step of PPO on the grid-world task: the
    anticipation network's step, and the actor's and critic's MLPs once to collect the
    step and, in each of `update_epochs` epochs, forward and backward (about 3 forwards)."""
    n_obs = gw.N_IN + hidden  # (r_t, c_{t-1}, h_{t-1})
    mlps = dense_flops((n_obs, *config.hidden, gw.N_ACTIONS)) + dense_flops(
        (n_obs, *config.hidden, 1)
    )
    network = dense_flops((gw.N_IN + hidden, hidden)) + dense_flops((hidden, horizon * gw.N_IN))
    return {"network": network, "mlps": mlps * (1 + 3 * config.update_epochs)}


def matmul_rate(name: str, batch: int, rows: int, width: int, flop: float, repeats: int):
    """Measured FLOP/s of `batch` independent chains of `[rows, width] @ [width, width]`
    float32 matmuls, the batch sharded over the devices; each chain runs in one loop
    (about `flop` operations in all) so that dispatch costs nothing."""
    key_x, key_w = jax.random.split(jax.random.key(1))
    x = sharded(jax.random.normal(key_x, (batch, rows, width), jnp.float32))
    w = sharded(jax.random.normal(key_w, (batch, width, width), jnp.float32))
    per_matmul = 2 * batch * rows * width * width
    iters = max(1, round(flop / per_matmul))

    def chain(x, w):  # each product feeds the next, so no matmul can be left out
        return jax.lax.fori_loop(0, iters, lambda _, x: (x @ w) * width**-0.5, x)

    compiled, _ = common.compile_ahead(chain, (x, w))
    _, times, _ = common.time_runs(compiled, (x, w), repeats)
    rate = per_matmul * iters / min(times)
    print(f"{name}: {rate / 1e9:.1f} GFLOP/s")
    return {"shape": [batch, rows, width, width], "matmuls": iters, "flop_per_s": rate}


def world_params_of(task):
    """The plain grid world's params for each agent's world (same robot parameters)."""
    return jax.vmap(lambda w, s: gw.GridWorld.params_for(w, start=s))(task.world, task.start)


def measure(name, fn, args, env_steps: int, repeats: int) -> dict:
    compiled, compile_s = common.compile_ahead(fn, args)
    first, times, _ = common.time_runs(compiled, args, repeats)
    best = min(times)
    print(f"{name}: {env_steps / best:,.0f} env steps/s (compile {compile_s:.1f} s)")
    return {
        "compile_s": compile_s,
        "first_run_s": first,
        "run_s": times,
        "env_steps": env_steps,
        "env_steps_per_s": env_steps / best,
    }


def sharded(tree):
    """`tree` with its leading (agent) axis split over every device, as a sweep shards."""
    agents = NamedSharding(Mesh(np.array(jax.devices()), ("agents",)), P("agents"))
    return jax.device_put(tree, agents)


def benchmark(args, ppo_config, dqn_config) -> dict:
    task = sharded(task_params(args.agents, args.hidden, args.horizon))
    keys = sharded(jax.random.split(jax.random.key(0), args.agents))
    n_envs, steps = ppo_config.num_envs, ppo_config.num_updates * ppo_config.num_steps
    env_steps = args.agents * ppo_config.env_steps
    rows = {
        "world": measure(
            "world",
            stepping(gw.GridWorld(), n_envs, steps),
            (keys, world_params_of(task)),
            env_steps,
            args.repeats,
        ),
        "task": measure(
            "task", stepping(GridFollow(), n_envs, steps), (keys, task), env_steps, args.repeats
        ),
        "ppo": measure(
            "ppo",
            jax.vmap(ppo.make_train(ppo_config, GridFollow()), (0, 0)),
            (keys, task),
            env_steps,
            args.repeats,
        ),
        "dqn": measure(
            "dqn",
            jax.vmap(dqn.make_train(dqn_config, GridFollow()), (0, 0)),
            (keys, task),
            args.agents * dqn_config.env_steps,
            args.repeats,
        ),
    }
    devices = len(jax.devices())
    minibatch = ppo_config.num_envs * ppo_config.num_steps // ppo_config.num_minibatches
    width = ppo_config.hidden[0]
    flop = 1e8 if args.smoke else 1e10  # matmul work per rate measured
    matmuls = {
        "square": matmul_rate("square matmul", devices, 1024, 1024, flop, args.repeats),
        "learner shape": matmul_rate(
            "learner-shape matmul", args.agents, minibatch, width, flop, args.repeats
        ),
    }
    flops = ppo_step_flops(ppo_config, args.hidden, args.horizon)
    per_step = sum(flops.values())
    ppo_rate = rows["ppo"]["env_steps_per_s"]
    return {
        "agents": args.agents,
        "network": {"hidden": args.hidden, "horizon": args.horizon},
        "matmuls": matmuls,
        "ppo_flops": {
            "per_env_step": flops,
            "achieved_flop_per_s": per_step * ppo_rate,
            "ceiling_env_steps_per_s": matmuls["learner shape"]["flop_per_s"] / per_step,
        },
        "ppo_config": vars_of(ppo_config),
        "dqn_config": vars_of(dqn_config),
        "programs": rows,
    }


def vars_of(config) -> dict:
    return {k: getattr(config, k) for k in config.__dataclass_fields__}


def markdown(result: dict, info: dict, command: str) -> str:
    rows = [
        (name, row["env_steps"], row["env_steps_per_s"], row["compile_s"])
        for name, row in result["programs"].items()
    ]
    net, flops = result["network"], result["ppo_flops"]
    return (
        f"# Learner throughput on the grid-world task\n\n{common.machine_markdown(info, command)}\n"
        f"{result['agents']} agents, networks of {net['hidden']} hidden units and "
        f"{net['horizon']} steps.\n\n"
        + common.markdown_table(("program", "env steps", "env steps / s", "compile s"), rows)
        + "\n## What bounds PPO\n\n"
        + common.markdown_table(
            ("dense-layer work", "value"),
            [
                ("anticipation network, FLOP per env step", flops["per_env_step"]["network"]),
                ("PPO's MLPs, FLOP per env step", flops["per_env_step"]["mlps"]),
                ("PPO achieved, GFLOP/s", flops["achieved_flop_per_s"] / 1e9),
                *(
                    (
                        f"{name} matmul {'x'.join(map(str, m['shape']))}, GFLOP/s",
                        m["flop_per_s"] / 1e9,
                    )
                    for name, m in result["matmuls"].items()
                ),
                (
                    "PPO ceiling at the learner-shape rate, env steps/s",
                    flops["ceiling_env_steps_per_s"],
                ),
            ],
        )
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=common.positive_int)
    parser.add_argument("--hidden", type=common.positive_int)
    parser.add_argument("--horizon", type=common.positive_int)
    parser.add_argument("--repeats", type=common.positive_int)
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, temporary folder")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    common.fill_defaults(args, SMOKE if args.smoke else DEFAULTS)
    out = common.output_folder(args.out, args.smoke)
    configs = (PPO_SMOKE, DQN_SMOKE) if args.smoke else (PPO_CONFIG, DQN_CONFIG)
    return common.run_and_write("learners", out, lambda: benchmark(args, *configs), markdown)


if __name__ == "__main__":
    sys.exit(main())
