"""Orbax checkpoints of a sweep: the newest few kept, a damaged one skipped with a warning."""

from __future__ import annotations

import logging
import sys
import warnings
from pathlib import Path

KEEP = 3


class NoCheckpointError(Exception):
    """A checkpoint folder without one readable checkpoint."""


class Checkpoints:
    """Numbered checkpoints of one pytree (a sweep saves states, metrics and next chunk)."""

    def __init__(self, folder: Path, create: bool = True):
        import jax
        import orbax.checkpoint as ocp

        self._ocp = ocp
        # In a run of several processes only process 0 holds (host) checkpoints: orbax
        # must not wait for the others at its barriers.
        alone = (
            {}
            if jax.process_count() == 1
            else {
                "multiprocessing_options": ocp.options.MultiprocessingOptions(
                    primary_host=jax.process_index(), active_processes={jax.process_index()}
                )
            }
        )
        self.manager = ocp.CheckpointManager(
            folder,
            options=ocp.CheckpointManagerOptions(max_to_keep=KEEP, create=create, **alone),
        )

    def save(self, step: int, tree) -> None:
        self.manager.save(step, args=self._ocp.args.StandardSave(tree))
        self.manager.wait_until_finished()

    def restore_latest(self, target=None):
        """The newest readable checkpoint, restored into the structure of `target` (or as
        saved: dicts, lists and numpy arrays, when `target` is None)."""
        _quiet_abandoned_reads()  # before restoring: a failed read's reports can come first
        for step in sorted(self.manager.all_steps(), reverse=True):
            try:
                return self.manager.restore(step, args=self._ocp.args.StandardRestore(target))
            except Exception as err:  # a damaged checkpoint: fall back to an older one
                warnings.warn(
                    f"checkpoint {step} is unreadable ({type(err).__name__}); "
                    "trying the previous one",
                    stacklevel=2,
                )
        raise NoCheckpointError(f"no readable checkpoint in {self.manager.directory}")

    def close(self) -> None:
        self.manager.close()


def _quiet_abandoned_reads() -> None:
    """A failed orbax restore abandons its other reads: their callbacks find its event loop
    closed and their tasks' errors are never retrieved, and each prints a traceback. The
    warning `restore_latest` gives says what happened; drop those two kinds of report (and
    only those)."""
    previous = sys.unraisablehook
    if getattr(previous, "drops_closed_event_loop_errors", False):
        return

    def hook(unraisable):
        if not (
            isinstance(unraisable.exc_value, RuntimeError)
            and str(unraisable.exc_value) == "Event loop is closed"
        ):
            previous(unraisable)

    hook.drops_closed_event_loop_errors = True
    sys.unraisablehook = hook
    logging.getLogger("asyncio").addFilter(
        lambda record: not record.getMessage().startswith("Task exception was never retrieved")
    )
