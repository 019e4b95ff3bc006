"""Complete-or-absent orbax checkpoints: train state, JSON counters and flat NumPy arrays.

Layout: ``<directory>/<step>/{state,meta,arrays,manifest}``, managed by
:class:`orbax.checkpoint.CheckpointManager` (keeps the newest ``max_to_keep``):

* ``state``    the train-state pytree (orbax ``StandardSave``);
* ``meta``     the loop's JSON counters;
* ``arrays``   a flat ``name -> numpy array`` dict (e.g. the replay buffer, see
  :meth:`haco_jax.buffer.ReplayBuffer.state_arrays`), one ``.npy`` file per array plus an
  ``index.json`` written last (no pickle);
* ``manifest`` shape, dtype and CRC-32 of every state leaf and every array (the CRCs cost about
  a second per GB on save and on restore; they catch garbled bytes that load without error).

**Atomicity.** All four items are written into ``<step>.orbax-checkpoint-tmp/`` and orbax renames
that folder to ``<step>/`` only after every item is on disk (on a local file system
``AtomicRenameTemporaryPath``: write ``commit_success.txt``, then one ``rename``). Orbax lists only
renamed folders as steps, so a process killed at any point of :meth:`Checkpointer.save` leaves
either the complete new checkpoint or none (the tmp folder is deleted by the next
:class:`Checkpointer`). Nothing is written into a step folder after the commit.

**Reading.** :meth:`Checkpointer.restore` checks the manifest against the template *before*
reading arrays: another tree or leaf shape raises :class:`CheckpointMismatchError` (the run was
made with other network settings; not corruption). Missing, truncated or garbled files, unreadable
JSON and CRC mismatches raise :class:`CheckpointError` with a one-line reason.
:meth:`Checkpointer.restore_latest` falls back from such a corrupt checkpoint to the next older
one, printing one warning line per skipped step.

Restoring needs a *template* state of the same config and shapes (``train_state.create(...)``):
the static fields (config, dims) come from it, the arrays from disk, so a restored state continues
bit-identically.

The ``arrays`` handler, the manifest and the errors live in :mod:`haco_jax.runs.checkpoint_io`.
"""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from haco_jax.runs import lock as run_lock
from haco_jax.runs.checkpoint_io import (
    TMP_MARK,
    ArraysRestore,
    ArraysSave,
    CheckpointError,
    CheckpointMismatchError,
    _phase,
    backup_path,
    build_manifest,
    check_shapes,
    quiet_closed_loop,
    read_manifest,
    recover_backups,
    remove_tmp_folders,
    set_aside,
    short_reason,
    verify_restored,
)

__all__ = ["ITEMS", "CheckpointError", "CheckpointMismatchError", "Checkpointer"]

ITEMS = ("state", "meta", "arrays", "manifest")


class Checkpointer:
    """Save/restore ``(state, counters, arrays)`` under ``directory``, keeping the last N."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 3, *, writer: bool = True):
        """``writer=True`` (the training run, which should hold :class:`haco_jax.runs.lock.RunLock`
        on the folder above ``directory``) first tidies up after a killed save: deletes
        ``<step>.orbax-checkpoint-tmp*`` folders and puts back a step that a killed re-save had
        moved aside. ``writer=False`` touches nothing on disk; so does ``writer=True`` while
        another live process holds that run lock (e.g. ``haco eval`` on a live run), since these
        folders may then be a save in progress."""
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, got {max_to_keep}")
        self.directory = os.path.abspath(os.fspath(directory))
        os.makedirs(self.directory, exist_ok=True)
        self._writer = bool(writer) and run_lock.held_by_other(os.path.dirname(self.directory)) is None
        if self._writer:
            remove_tmp_folders(self.directory)
            recover_backups(self.directory)
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep,
                enable_async_checkpointing=False,
                create=True,
                cleanup_tmp_directories=False,  # done synchronously above (orbax: in background)
            ),
            item_names=ITEMS,
        )

    # -- writing -----------------------------------------------------------------------------
    def save(
        self,
        step: int,
        state: Any,
        counters: dict | None = None,
        arrays: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        """Write checkpoint ``step``: ``state`` (a pytree), ``counters`` (JSON-serialisable) and
        ``arrays`` (flat ``name -> numpy array``, e.g. ``{"buffer/obs": ..., "prefetch": ...}``;
        0-d arrays for scalars) in ONE atomic orbax commit: after a kill at any point the step
        is either complete or absent. Re-saving an existing step moves the old one aside
        (``replaced-<step>.bak``) and drops it only after the new commit; a kill in between puts
        it back on the next :class:`Checkpointer`. Blocks until written; returns nothing."""
        step = int(step)
        host_state = jax.tree_util.tree_map(np.asarray, state)
        host_arrays = {str(k): np.asarray(v) for k, v in (arrays or {}).items()}
        for name, value in host_arrays.items():
            if value.dtype == object:
                raise TypeError(f"array {name!r} has dtype object; only plain numpy arrays are saved")
        manifest = build_manifest(host_state, host_arrays)
        _phase("begin")
        for name in os.listdir(self.directory):  # a killed earlier try at this very step
            if name.startswith(f"{step}{TMP_MARK}"):
                shutil.rmtree(os.path.join(self.directory, name), ignore_errors=True)
        backup = None
        if step in self._manager.all_steps():  # e.g. a periodic and a final save at one step
            backup = backup_path(self.directory, step)
            if os.path.exists(backup):
                shutil.rmtree(backup)
            os.rename(os.path.join(self.directory, str(step)), backup)
            self._manager.reload()
            _phase("replace_moved")
        self._manager.save(
            step,
            args=ocp.args.Composite(
                arrays=ArraysSave(host_arrays),  # a blocking item: written first
                state=ocp.args.StandardSave(host_state),
                meta=ocp.args.JsonSave(dict(counters or {})),
                manifest=ocp.args.JsonSave(manifest),
            ),
            force=True,
        )
        self._manager.wait_until_finished()
        _phase("committed")
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)

    # -- listing -----------------------------------------------------------------------------
    def steps(self) -> list[int]:
        """Committed steps, oldest first (tmp folders of unfinished saves are not steps)."""
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        """The newest committed step (not checked for corruption), or None."""
        return self._manager.latest_step()

    # -- reading -----------------------------------------------------------------------------
    def restore(self, template: Any, step: int | None = None) -> tuple[Any, dict, dict]:
        """``(state, counters, arrays)`` of ``step`` (default: the newest) with ``state`` shaped
        like ``template``; ``arrays`` is ``{}`` when none were saved.

        Raises :class:`CheckpointMismatchError` when the saved tree/shapes differ from the
        template's (checked from the manifest before any array is read), :class:`CheckpointError`
        (one line: ``checkpoint <step> is unreadable (<reason>)``) when the checkpoint is
        incomplete or corrupt, ``FileNotFoundError`` when there is no checkpoint at all."""
        step = self.latest_step() if step is None else int(step)
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {self.directory}")
        if not os.path.isdir(os.path.join(self.directory, str(step))):
            raise CheckpointError(f"checkpoint {step} is unreadable (its folder is missing)")
        manifest = read_manifest(self.directory, step)
        check_shapes(self.directory, step, manifest, template)
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template)
        try:
            restored = self._manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract),
                    meta=ocp.args.JsonRestore(),
                    arrays=ArraysRestore(),
                ),
            )
            host_state = jax.tree_util.tree_map(np.asarray, restored["state"])
            counters = restored["meta"]
            arrays = dict(restored["arrays"] or {})
            if counters is None or not isinstance(counters, dict):
                raise ValueError("meta is not a JSON object")
        except CheckpointError:
            raise
        except Exception as e:  # noqa: BLE001 -- orbax / tensorstore / json / numpy errors on damaged files
            raise CheckpointError(f"checkpoint {step} is unreadable ({short_reason(e)})") from None
        verify_restored(step, manifest, host_state, arrays)
        state = jax.tree_util.tree_map(lambda t, x: jax.numpy.asarray(x, dtype=t.dtype), template, restored["state"])
        return state, dict(counters), arrays

    def restore_latest(self, template: Any) -> tuple[int, Any, dict, dict]:
        """``(step, state, counters, arrays)`` of the newest *intact* checkpoint.

        Tries the newest step; while one is incomplete or corrupt (missing or truncated files,
        unreadable JSON, CRC or shape mismatch against its own manifest) it moves to the next
        older one. Once an intact one is found it prints, to stderr, one line per skipped step:
        ``warning: checkpoint <step> is unreadable (<short reason>); using <older step>``.
        Raises :class:`CheckpointMismatchError` at once when a checkpoint was made with other
        network settings (no fallback), and :class:`CheckpointError` (one line) when there is
        no checkpoint or none is intact. A writer (``writer=True``) that found an intact one
        renames each skipped folder to ``corrupt-<step>`` so it stops shadowing newer saves;
        when none is intact nothing is renamed."""
        self._manager.reload()
        steps = sorted(self.steps(), reverse=True)
        if not steps:
            raise CheckpointError(f"no checkpoint under {self.directory}")
        skipped: list[tuple[int, str]] = []
        for step in steps:
            try:
                with quiet_closed_loop():
                    state, counters, arrays = self.restore(template, step)
            except CheckpointMismatchError:
                raise
            except CheckpointError as e:
                reason = str(e).replace(os.path.join(self.directory, ""), "")
                prefix = f"checkpoint {step} is unreadable ("
                if reason.startswith(prefix) and reason.endswith(")"):
                    reason = reason[len(prefix) : -1]
                skipped.append((step, reason))
                continue
            for bad, reason in skipped:
                print(
                    f"warning: checkpoint {bad} is unreadable ({reason}); using {step}",
                    file=sys.stderr,
                    flush=True,
                )
                if self._writer:
                    set_aside(self.directory, bad)
            if skipped and self._writer:
                self._manager.reload()
            return step, state, counters, arrays
        detail = "; ".join(f"{s}: {r}" for s, r in skipped)
        raise CheckpointError(f"no intact checkpoint under {self.directory} ({detail})")

    def close(self) -> None:
        self._manager.close()
