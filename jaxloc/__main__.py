"""`jaxloc COMMAND [options]`: one console script for jaxloc's commands, beside their
`python -m` forms (`jaxloc sweep grid_world --quick` is `python -m jaxloc.sweep grid_world
--quick`, `jaxloc ablation fidelity` is `python -m jaxloc.ablation fidelity`). Also
`python -m jaxloc COMMAND`."""

from __future__ import annotations

import importlib
import sys

from jaxloc.runtime.cli import use_every_core

# Command -> its module; each module's `main(argv)` parses the rest.
COMMANDS = {
    "sweep": "jaxloc.sweep",
    "ablation": "jaxloc.ablation",
    "plots": "jaxloc.plots",
    "localization": "jaxloc.localization",
    "learner_comparison": "jaxloc.learner_comparison",
    "corner_payoff": "jaxloc.corner_payoff",
    "route_errors": "jaxloc.route_errors",
}
# The commands that shard over every core, as their `python -m` forms do.
EVERY_CORE = ("sweep", "ablation")
USAGE = f"usage: jaxloc {{{','.join(COMMANDS)}}} [options]  (jaxloc COMMAND --help for its own)"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] in (["-h"], ["--help"]):
        print(USAGE)
        return 0
    if not argv or argv[0] not in COMMANDS:
        given = f"unknown command {argv[0]!r}" if argv else "no command given"
        print(f"{USAGE}\nerror: {given}", file=sys.stderr)
        return 2
    name, rest = argv[0], argv[1:]
    if name in EVERY_CORE:
        use_every_core()  # before the command's imports start JAX
    return importlib.import_module(COMMANDS[name]).main(rest)


if __name__ == "__main__":
    sys.exit(main())
