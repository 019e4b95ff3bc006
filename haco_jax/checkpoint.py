"""Orbax checkpoints of the train state plus a small JSON of loop counters.

Layout: ``<directory>/<step>/{state,meta}`` managed by :class:`orbax.checkpoint.CheckpointManager`
(keeps the newest ``max_to_keep``). Restoring needs a *template* state of the same config and
shapes (``train_state.create(...)``): the static fields (config, dims) come from it, the arrays
from disk, so a restored state continues bit-identically.
"""

from __future__ import annotations

import os
from typing import Any, Optional

import jax
import numpy as np
import orbax.checkpoint as ocp


class Checkpointer:
    """Save/restore ``(state, counters)`` pairs under ``directory``, keeping the last N."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 3):
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, got {max_to_keep}")
        self.directory = os.path.abspath(os.fspath(directory))
        os.makedirs(self.directory, exist_ok=True)
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep, enable_async_checkpointing=False, create=True
            ),
            item_names=("state", "meta"),
        )

    def save(self, step: int, state: Any, counters: Optional[dict] = None) -> None:
        """Write ``state`` (a pytree) and ``counters`` (JSON-serialisable) as checkpoint ``step``
        (replacing an existing checkpoint of that step)."""
        host_state = jax.tree_util.tree_map(np.asarray, state)
        if int(step) in self._manager.all_steps():  # e.g. a periodic and a final save at one step
            self._manager.delete(int(step))
        self._manager.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(host_state),
                meta=ocp.args.JsonSave(dict(counters or {})),
            ),
            force=True,
        )
        self._manager.wait_until_finished()

    def steps(self) -> list[int]:
        """Checkpointed steps, oldest first."""
        return sorted(self._manager.all_steps())

    def latest_step(self) -> Optional[int]:
        return self._manager.latest_step()

    def restore(self, template: Any, step: Optional[int] = None) -> tuple[Any, dict]:
        """``(state, counters)`` of ``step`` (default: the latest) shaped like ``template``."""
        step = self.latest_step() if step is None else int(step)
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {self.directory}")
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template)
        restored = self._manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()
            ),
        )
        state = jax.tree_util.tree_map(
            lambda t, x: jax.numpy.asarray(x, dtype=t.dtype), template, restored["state"]
        )
        return state, dict(restored["meta"] or {})

    def close(self) -> None:
        self._manager.close()
