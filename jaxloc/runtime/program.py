"""One compiled program for a whole sweep (docs/running.md, *How a sweep becomes one program*).

Every shape group of a plan advances through the same jitted chunk function: per
experiment, a `lax.scan` over the chunk's evaluation blocks. How a group's batch of
experiments is executed is the *batch strategy*:

* `vmap`: all experiments of a device at once (accelerators);
* `map`: one experiment at a time, its weights resident in cache (CPU);
* `chunkK`: `K` experiments at a time (`lax.map` with `batch_size=K`);
* `vmap+E`, `chunkK+E`: as `vmap` / `chunkK`, each batch run with `E` extra copies of its
  last experiment, whose results are dropped. On the CPU a batch of 16 small networks
  compiles to vector code where one of 15 does not (`auto_strategies`).

The experiment axis is sharded over the devices with `jax.shard_map`. Each group's batch
is padded to a multiple of the device count by repeating its last experiment (the repeats
are dropped from the results) and dealt out in strides: device `d` of `D` runs
experiments `d, d + D, d + 2D, ...`, so that a group whose rows come in runs of equal
cost gives every device the same mix. Host-side order (results, checkpoints) is always
the plan's.

In a run of several processes (`jaxloc.runtime.distributed`) the mesh holds every process's
devices: each process places its own shards, from the host copy of the plan that every
process builds alike, and the chunk's results are gathered from all of them.
"""

from __future__ import annotations

import re
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxloc.models import elman
from jaxloc.runtime import distributed
from jaxloc.runtime.plan import Plan
from jaxloc.runtime.protocol import Experiment

AXIS = "exp"


def parse_strategy(name: str) -> tuple[str, int, int]:
    """`"vmap" | "map" | "chunkK"`, optionally `+E` (not for `map`) -> `(kind, K, E)`, `K`
    0 for `vmap` and `map`; raises `ValueError` on anything else."""
    match = re.fullmatch(r"(vmap|map|chunk([1-9][0-9]*))(?:\+([1-9][0-9]*))?", name)
    if match is None or (match[1] == "map" and match[3]):
        raise ValueError(
            f"unknown batch strategy {name!r} (use auto, vmap, map or chunkK, "
            "e.g. chunk4; vmap and chunkK may add +E padding copies, e.g. vmap+1)"
        )
    kind = "chunk" if match[2] else match[1]
    return kind, int(match[2] or 0), int(match[3] or 0)


# Per-core cache share for the experiments a CPU device runs at once. Measured on a 2-core
# EPYC (1 MiB L2 per core): chunks of k experiments whose states total about this much
# beat both `map` (per-op overhead) and `vmap` of the whole batch (cache misses).
CPU_CACHE_BUDGET = 512 * 1024


def device_share(n: int, n_devices: int) -> int:
    """Experiments each device holds of a group of `n`, padding included."""
    return -(-n // n_devices)


def device_order(n: int, n_devices: int) -> np.ndarray:
    """Which experiment sits at each position of the sharded batch axis: device `d` holds
    positions `[d * share, (d + 1) * share)`, filled with experiments `d, d + D, ...`;
    past the last experiment it is repeated (padding)."""
    share = device_share(n, n_devices)
    padded = np.minimum(np.arange(share * n_devices), n - 1)
    return padded.reshape(share, n_devices).T.reshape(-1)


def uniform_span(group, n_devices: int) -> int:
    """The largest batch size that never mixes values of `group.cost_column` on a device
    and divides each device's share: the gcd of the share and every position where the
    column changes value along a device's experiments."""
    share = device_share(group.size, n_devices)
    if group.cost_column is None:
        return share
    cost = group.rows[group.cost_column][device_order(group.size, n_devices)]
    cost = cost.reshape(n_devices, share)
    changes = np.nonzero((cost[:, 1:] != cost[:, :-1]).any(axis=0))[0] + 1
    return int(np.gcd.reduce(np.append(changes, share)))


# On the CPU, the small kernels (sigmoids, deltas) of networks of up to this many hidden
# units compile to vector code across the batch only when the batch is a multiple of
# `elman.LANES` or at least twice that; other batches run scalar code, 1.12x-1.29x slower
# per experiment (results/benchmarks/REPORT.md, *Padding the batches of narrow networks*).
NARROW_HIDDEN = 32


def vector_padding(group, k: int) -> int:
    """Copies to add to a CPU batch of `k` experiments of `group` so that it compiles to
    vector code: up to the next multiple of `elman.LANES`, where that adds at most one
    copy per 7 experiments (the measured gain outweighs it), for groups whose
    `static.hidden` is at most `NARROW_HIDDEN`."""
    hidden = getattr(group.static, "hidden", None)
    if hidden is None or hidden > NARROW_HIDDEN or k >= 2 * elman.LANES:
        return 0
    extra = -k % elman.LANES
    return extra if 7 * extra <= k else 0


def auto_strategies(
    experiment, plan: Plan, platform: str, n_devices: int | None = None
) -> list[str]:
    """One strategy per group: `vmap` on accelerators; on CPU, chunks sized so that the
    chunk's training state fits `CPU_CACHE_BUDGET`, and (the largest such size) dividing
    `uniform_span`: each device's share, since a remainder compiles the body a second
    time, and the runs of equal cost, since a mixed batch runs every loop to its longest.
    Batches of narrow networks get the copies `vector_padding` adds."""
    if platform != "cpu":
        return ["vmap"] * len(plan.groups)
    n_devices = n_devices or len(jax.devices())
    strategies = []
    for group in plan.groups:
        row = jax.tree.map(lambda column: column[0], group.rows)
        state = jax.eval_shape(lambda r, g=group: experiment.init(g.static, r, plan.data), row)
        state_bytes = sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(state))
        share = device_share(group.size, n_devices)
        span = uniform_span(group, n_devices)
        fits = max(1, CPU_CACHE_BUDGET // state_bytes)
        k = max(d for d in range(1, min(fits, span) + 1) if span % d == 0)
        strategy = "map" if k == 1 else "vmap" if k == share else f"chunk{k}"
        extra = vector_padding(group, k)
        strategies.append(f"{strategy}+{extra}" if extra else strategy)
    return strategies


def check_strategies(plan: Plan, strategies: list[str], n_devices: int) -> None:
    """Raise `ValueError` for a strategy that cannot run its group: a padded chunk must
    divide each device's share, since the padding copies are appended per chunk."""
    for group, strategy in zip(plan.groups, strategies):
        kind, k, extra = parse_strategy(strategy)
        share = device_share(group.size, n_devices)
        if extra and kind == "chunk" and share % k:
            raise ValueError(
                f"{strategy}: chunks of {k} do not divide the {share} "
                f"experiments of group {group.name} on each device"
            )


def _apply(strategy: str, fn, *batched):
    kind, k, extra = parse_strategy(strategy)
    if extra:
        return _padded_chunks(fn, batched, k or _batch_size(batched), extra)
    if kind == "vmap":
        return jax.vmap(fn)(*batched)
    return jax.lax.map(lambda args: fn(*args), batched, batch_size=k or None)


def _batch_size(batched) -> int:
    return jax.tree.leaves(batched)[0].shape[0]


def _padded_chunks(fn, batched, k: int, extra: int):
    """`vmap(fn)` over chunks of `k` experiments in turn (`lax.map`), each chunk run with
    `extra` copies of its last experiment appended; their results are dropped."""
    n = _batch_size(batched)

    def split(leaf):
        chunks = leaf.reshape(n // k, k, *leaf.shape[1:])
        copies = jnp.repeat(chunks[:, -1:], extra, axis=1)
        return jnp.concatenate([chunks, copies], axis=1)

    out = jax.lax.map(lambda args: jax.vmap(fn)(*args), jax.tree.map(split, batched))
    return jax.tree.map(lambda leaf: leaf[:, :k].reshape(n, *leaf.shape[2:]), out)


class Program:
    """The compiled sweep: `init()` the states, then `chunk(states, first_eval)` repeatedly."""

    def __init__(self, experiment: Experiment, plan: Plan, strategies: list[str], devices=None):
        if len(strategies) != len(plan.groups):
            raise ValueError(f"need one strategy per group ({len(plan.groups)})")
        self.experiment, self.plan, self.strategies = experiment, plan, list(strategies)
        self.devices = list(devices or jax.devices())
        check_strategies(plan, strategies, len(self.devices))
        self.mesh = Mesh(np.array(self.devices), (AXIS,))
        self.batched = NamedSharding(self.mesh, P(AXIS))
        self.replicated = NamedSharding(self.mesh, P())
        self.sizes = [g.size for g in plan.groups]
        # Per group: plan row at each sharded position, and the position of each plan row.
        self.orders = [device_order(n, len(self.devices)) for n in self.sizes]
        self.positions = [
            np.argsort(order, kind="stable")[:n] for order, n in zip(self.orders, self.sizes)
        ]
        self.rows = tuple(
            place(jax.tree.map(lambda v, o=order: v[o], g.rows), self.batched)
            for g, order in zip(plan.groups, self.orders)
        )
        self.data = place(plan.data, self.replicated)
        self.evals_per_chunk = plan.chunk_passes // plan.eval_every
        self._init = jax.jit(self._sharded(self._init_local, (P(AXIS), P())))
        self._chunk = jax.jit(
            self._sharded(self._chunk_local, (P(AXIS), P(AXIS), P(), P())), donate_argnums=0
        )
        self._compiled = None

    def _sharded(self, local_fn, in_specs):
        """shard_map over the experiment axis (`P(AXIS)`); `P()` arguments are replicated."""
        return jax.shard_map(
            local_fn, mesh=self.mesh, in_specs=in_specs, out_specs=P(AXIS), check_vma=False
        )

    def _init_local(self, rows, data):
        out = []
        for group, strategy, group_rows in zip(self.plan.groups, self.strategies, rows):
            fn = lambda row, g=group: self.experiment.init(g.static, row, data)  # noqa: E731
            out.append(_apply(strategy, fn, group_rows))
        return tuple(out)

    def _chunk_local(self, states, rows, data, first_eval):
        new_states, chunk_metrics = [], []
        for group, strategy, state, group_rows in zip(
            self.plan.groups, self.strategies, states, rows
        ):

            def one_experiment(state, row, spec=group.static):
                def body(state, i):
                    return self.experiment.block(spec, state, row, data, first_eval + i)

                return jax.lax.scan(body, state, jnp.arange(self.evals_per_chunk))

            state, values = _apply(strategy, one_experiment, state, group_rows)
            new_states.append(state)
            chunk_metrics.append(values)
        return tuple(new_states), tuple(chunk_metrics)

    def init(self):
        """Initial states: a tuple (one per group) of pytrees with a sharded batch axis."""
        return self._init(self.rows, self.data)

    def compile(self, states) -> float:
        """Compile the chunk program ahead of time; returns the seconds taken."""
        start = time.perf_counter()
        self._compiled = self._chunk.lower(states, self.rows, self.data, jnp.int32(0)).compile()
        return time.perf_counter() - start

    def compiled_text(self) -> str:
        """The optimized HLO of the compiled chunk program (after `compile`)."""
        if self._compiled is None:
            raise RuntimeError("compile the program first")
        return self._compiled.as_text()

    def chunk(self, states, first_eval: int):
        """Advance every experiment one chunk. Returns `(states, metrics)`, metrics a tuple of
        host arrays `[group size, evals_per_chunk, n_metrics]` (padding dropped)."""
        states, values = self.advance(states, first_eval)
        return states, self.host_metrics(values)

    def advance(self, states, first_eval: int):
        """`chunk` without the metrics' trip to the host: `(states, metrics)` on the devices."""
        if self._compiled is None:
            self.compile(states)
        return self._compiled(states, self.rows, self.data, jnp.int32(first_eval))

    def host_metrics(self, values):
        """Host copies of `advance`'s metrics in plan order, without the padding rows."""
        return [np.asarray(v)[p] for v, p in zip(distributed.gather(values), self.positions)]

    def to_host(self, states):
        """Host copy of the states in plan order, without the padding rows (a checkpoint
        therefore does not depend on the device count)."""
        host = distributed.gather(states)
        return tuple(
            jax.tree.map(lambda a, p=p: np.asarray(a)[p], group)
            for group, p in zip(host, self.positions)
        )

    def to_device(self, host_states):
        """Inverse of `to_host`: deal out (and pad) for this program's devices and shard."""
        dealt = tuple(
            jax.tree.map(lambda a, o=o: np.asarray(a)[o], group)
            for group, o in zip(host_states, self.orders)
        )
        return place(dealt, self.batched)


def place(tree, sharding):
    """`jax.device_put` of a host pytree where this process holds every device of
    `sharding`; otherwise each process puts its own devices' shards of the global arrays
    (the host pytree is the same in every process)."""
    if sharding.is_fully_addressable:
        return jax.device_put(tree, sharding)

    def shards(leaf):
        host = np.asarray(leaf)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(shards, tree)
