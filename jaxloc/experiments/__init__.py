"""One module per experiment. Each provides `Config` (a frozen dataclass read from
`sweeps/NAME.toml`), `validate(cfg)`, `make_plan(cfg)`, and the per-experiment pure
functions `init(spec, row, data)` and `block(spec, state, row, data, eval_index)` that
the program runner batches, shards and scans."""

from jaxloc.experiments import alternating, grid_world, grid_world_rl

EXPERIMENTS = {"grid_world": grid_world, "alternating": alternating,
               "grid_world_rl": grid_world_rl}
