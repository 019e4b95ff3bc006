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
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import sys
import zlib
from collections.abc import Callable, Mapping
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp
from etils import epath

from haco_jax import run_lock

ITEMS = ("state", "meta", "arrays", "manifest")
_BACKUP_PREFIX = "replaced-"  # "<dir>/replaced-<step>.bak": a step being re-saved (see save)
_BACKUP_SUFFIX = ".bak"
_TMP_MARK = ".orbax-checkpoint-tmp"  # orbax's uncommitted step folders: "<step>.orbax-checkpoint-tmp*"

# Test hook: called with a phase name at each point of a save ("begin", "replace_moved",
# "arrays_partial", "arrays_written", "committed"); tests set it to kill the process there.
_PHASE_HOOK: Callable[[str], None] | None = None


def _phase(name: str) -> None:
    if _PHASE_HOOK is not None:
        _PHASE_HOOK(name)


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used; the message is one line."""


class CheckpointMismatchError(CheckpointError):
    """The checkpoint's tree or leaf shapes differ from the template's: the run was saved with
    other network settings. Not corruption, so :meth:`Checkpointer.restore_latest` does not fall
    back to an older checkpoint on it."""


def _crc(array: np.ndarray) -> int:
    return zlib.crc32(memoryview(np.ascontiguousarray(array)).cast("B")) & 0xFFFFFFFF


def _describe(array: np.ndarray) -> dict:
    return {"shape": list(array.shape), "dtype": str(array.dtype), "crc32": _crc(array)}


def _short(exc: BaseException, limit: int = 160) -> str:
    """One short line for an exception (orbax/tensorstore messages can span dozens of lines)."""
    text = str(exc).strip().splitlines()
    line = text[0].strip() if text else ""
    line = f"{type(exc).__name__}: {line}" if line else type(exc).__name__
    return line if len(line) <= limit else line[: limit - 3] + "..."


# -- the "arrays" item: flat dict of numpy arrays as .npy files ---------------------------------
class _ArraysHandler(ocp.CheckpointHandler):
    """Writes ``{name: ndarray}`` as ``<i>.npy`` files and then ``index.json`` (name -> file)."""

    def save(self, directory: epath.Path, args: _ArraysSave) -> None:
        directory = epath.Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        index = {}
        for i, (name, value) in enumerate(args.arrays.items()):
            filename = f"{i:04d}.npy"
            with open(os.fspath(directory / filename), "wb") as f:
                np.save(f, np.asarray(value), allow_pickle=False)
            index[name] = filename
            if i == 0:
                _phase("arrays_partial")
        _phase("arrays_written")
        (directory / "index.json").write_text(json.dumps(index))

    def restore(self, directory: epath.Path, args: _ArraysRestore | None = None) -> dict:
        directory = epath.Path(directory)
        index = json.loads((directory / "index.json").read_text())
        out = {}
        for name, filename in index.items():
            with open(os.fspath(directory / filename), "rb") as f:
                out[name] = np.load(f, allow_pickle=False)
        return out

    def metadata(self, directory: epath.Path) -> None:
        return None


@ocp.args.register_with_handler(_ArraysHandler, for_save=True)
@dataclasses.dataclass
class _ArraysSave(ocp.args.CheckpointArgs):
    arrays: Mapping[str, np.ndarray]


@ocp.args.register_with_handler(_ArraysHandler, for_restore=True)
@dataclasses.dataclass
class _ArraysRestore(ocp.args.CheckpointArgs):
    pass


@contextlib.contextmanager
def _quiet_closed_loop():
    """When tensorstore fails on a damaged file, a late callback into orbax's closed event loop
    prints an "Exception ignored ... Event loop is closed" traceback; drop just that one."""
    previous = sys.unraisablehook

    def hook(unraisable):
        exc = unraisable.exc_value
        if isinstance(exc, RuntimeError) and "Event loop is closed" in str(exc):
            return
        previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def _leaf_paths(tree: Any) -> list[tuple[str, Any]]:
    return [(jax.tree_util.keystr(p), x) for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]]


class Checkpointer:
    """Save/restore ``(state, counters, arrays)`` under ``directory``, keeping the last N."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 3, *, writer: bool = True):
        """``writer=True`` (the training run, which should hold :class:`haco_jax.run_lock.RunLock`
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
            self._remove_tmp_folders()
            self._recover_backups()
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

    def _backup_path(self, step: int) -> str:
        return os.path.join(self.directory, f"{_BACKUP_PREFIX}{step}{_BACKUP_SUFFIX}")

    def _remove_tmp_folders(self) -> None:
        """Delete the uncommitted folders of saves that were killed (never listed as steps)."""
        for name in os.listdir(self.directory):
            head, sep, _ = name.partition(_TMP_MARK)
            if sep and head.isdigit():
                shutil.rmtree(os.path.join(self.directory, name), ignore_errors=True)

    def _recover_backups(self) -> None:
        """A re-save of step N killed before its commit left ``replaced-N.bak`` and no ``N``:
        put the old checkpoint back. With both present the re-save committed: drop the copy."""
        for name in os.listdir(self.directory):
            if not (name.startswith(_BACKUP_PREFIX) and name.endswith(_BACKUP_SUFFIX)):
                continue
            step = name[len(_BACKUP_PREFIX) : -len(_BACKUP_SUFFIX)]
            backup, final = os.path.join(self.directory, name), os.path.join(self.directory, step)
            if not step.isdigit():
                continue
            if os.path.exists(final):
                shutil.rmtree(backup, ignore_errors=True)
            else:
                os.rename(backup, final)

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
        manifest = {
            "format": 1,
            "state": {path: _describe(x) for path, x in _leaf_paths(host_state)},
            "arrays": {name: _describe(x) for name, x in host_arrays.items()},
        }
        _phase("begin")
        for name in os.listdir(self.directory):  # a killed earlier try at this very step
            if name.startswith(f"{step}{_TMP_MARK}"):
                shutil.rmtree(os.path.join(self.directory, name), ignore_errors=True)
        backup = None
        if step in self._manager.all_steps():  # e.g. a periodic and a final save at one step
            backup = self._backup_path(step)
            if os.path.exists(backup):
                shutil.rmtree(backup)
            os.rename(os.path.join(self.directory, str(step)), backup)
            self._manager.reload()
            _phase("replace_moved")
        self._manager.save(
            step,
            args=ocp.args.Composite(
                arrays=_ArraysSave(host_arrays),  # a blocking item: written first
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
    def _read_manifest(self, step: int) -> dict:
        path = os.path.join(self.directory, str(step), "manifest", "metadata")
        try:
            with open(path) as f:
                manifest = json.load(f)
            if not isinstance(manifest, dict) or manifest.get("format") != 1:
                raise ValueError("unknown manifest format")
            return manifest
        except FileNotFoundError:
            raise CheckpointError(f"checkpoint {step} is unreadable (manifest/metadata is missing)") from None
        except (OSError, ValueError) as e:
            raise CheckpointError(f"checkpoint {step} is unreadable (manifest: {_short(e)})") from None

    def _check_shapes(self, step: int, manifest: dict, template: Any) -> None:
        saved = manifest.get("state") or {}
        expected = _leaf_paths(template)
        hint = "the run was made with other network settings"
        for path, leaf in expected:
            shape = tuple(np.shape(leaf))
            if path not in saved:
                raise CheckpointMismatchError(
                    f"checkpoint {step} under {self.directory} does not fit this config "
                    f"({hint}): it has no leaf state{path} (shape {shape} here)"
                )
            if tuple(saved[path]["shape"]) != shape:
                raise CheckpointMismatchError(
                    f"checkpoint {step} under {self.directory} does not fit this config "
                    f"({hint}): state{path} has shape {tuple(saved[path]['shape'])} there, "
                    f"{shape} here"
                )
        extra = sorted(set(saved) - {p for p, _ in expected})
        if extra:
            raise CheckpointMismatchError(
                f"checkpoint {step} under {self.directory} does not fit this config ({hint}): "
                f"it has leaf state{extra[0]} that this config lacks"
            )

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
        manifest = self._read_manifest(step)
        self._check_shapes(step, manifest, template)
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template)
        try:
            restored = self._manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract),
                    meta=ocp.args.JsonRestore(),
                    arrays=_ArraysRestore(),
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
            raise CheckpointError(f"checkpoint {step} is unreadable ({_short(e)})") from None
        for path, leaf in _leaf_paths(host_state):
            saved = manifest["state"][path]
            if str(leaf.dtype) == saved["dtype"] and _describe(leaf) != saved:
                raise CheckpointError(f"checkpoint {step} is unreadable (state{path} differs from its manifest)")
        saved_arrays = manifest.get("arrays") or {}
        if set(arrays) != set(saved_arrays):
            raise CheckpointError(f"checkpoint {step} is unreadable (the arrays differ from the manifest)")
        for name, value in arrays.items():
            if _describe(value) != saved_arrays[name]:
                raise CheckpointError(f"checkpoint {step} is unreadable (array {name!r} differs from its manifest)")
        state = jax.tree_util.tree_map(lambda t, x: jax.numpy.asarray(x, dtype=t.dtype), template, restored["state"])
        return state, dict(counters), arrays

    def _set_aside(self, step: int) -> None:
        """Rename a corrupt step folder to ``corrupt-<step>[-k]`` (not a step for orbax): later
        saves, the keep-last-N clean-up and restores no longer see it; it is kept to inspect."""
        source = os.path.join(self.directory, str(step))
        target, k = os.path.join(self.directory, f"corrupt-{step}"), 1
        while os.path.exists(target):
            target, k = os.path.join(self.directory, f"corrupt-{step}-{k}"), k + 1
        try:
            os.rename(source, target)
        except OSError:
            pass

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
                with _quiet_closed_loop():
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
                    self._set_aside(bad)
            if skipped and self._writer:
                self._manager.reload()
            return step, state, counters, arrays
        detail = "; ".join(f"{s}: {r}" for s, r in skipped)
        raise CheckpointError(f"no intact checkpoint under {self.directory} ({detail})")

    def close(self) -> None:
        self._manager.close()
