"""One module per experiment, each an `Experiment` (`jaxloc.runtime.protocol`):
`Config` (a frozen dataclass read from `sweeps/NAME.toml`), `validate(cfg)`,
`make_plan(cfg)`, the per-experiment pure functions `init(spec, row, data)` and
`block(spec, state, row, data, eval_index)` that the program runner batches, shards and
scans, and `finish(cfg, plan, states, out)` (or None), run once on the final states."""

from jaxloc.experiments import (
    alternating,
    grid_world,
    grid_world_anchored,
    grid_world_bootstrap,
    grid_world_dqn,
    grid_world_imitation,
    grid_world_ppo,
    grid_world_recognition,
    grid_world_rl,
    sonar,
    sonar_dqn,
    sonar_ppo,
    sonar_recognition,
    sonar_rl,
)

EXPERIMENTS = {
    "grid_world": grid_world,
    "alternating": alternating,
    "grid_world_rl": grid_world_rl,
    "grid_world_ppo": grid_world_ppo,
    "grid_world_dqn": grid_world_dqn,
    "grid_world_imitation": grid_world_imitation,
    "grid_world_anchored": grid_world_anchored,
    "grid_world_recognition": grid_world_recognition,
    "grid_world_bootstrap": grid_world_bootstrap,
    "sonar": sonar,
    "sonar_rl": sonar_rl,
    "sonar_ppo": sonar_ppo,
    "sonar_dqn": sonar_dqn,
    "sonar_recognition": sonar_recognition,
}
