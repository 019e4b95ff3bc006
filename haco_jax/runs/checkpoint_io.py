"""The on-disk parts of :mod:`haco_jax.runs.checkpoint`: errors, the ``arrays`` item, the manifest, folders.

* :class:`ArraysHandler` (orbax ``CheckpointHandler``) writes the ``arrays`` item, a flat
  ``name -> numpy array`` dict, as one ``<i>.npy`` file per array plus an ``index.json`` written
  last (no pickle). Its orbax type string stays ``haco_jax.checkpoint._ArraysHandler`` (its name
  before it moved here), so the ``_CHECKPOINT_METADATA`` of new checkpoints reads as it did, and
  checkpoints written before the move restore: orbax looks the handler up by that string in its
  registry, it does not import it.
* The ``manifest`` item: shape, dtype and CRC-32 of every state leaf and every array
  (:func:`build_manifest`), read back by :func:`read_manifest`, checked against a template before
  any array is read (:func:`check_shapes`) and against the restored values after
  (:func:`verify_restored`).
* The step folders: :func:`remove_tmp_folders` and :func:`recover_backups` tidy up after a killed
  save, :func:`set_aside` renames a corrupt step to ``corrupt-<step>``.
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

MANIFEST_FORMAT = 1
BACKUP_PREFIX = "replaced-"  # "<dir>/replaced-<step>.bak": a step being re-saved (see Checkpointer.save)
BACKUP_SUFFIX = ".bak"
TMP_MARK = ".orbax-checkpoint-tmp"  # orbax's uncommitted step folders: "<step>.orbax-checkpoint-tmp*"


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used; the message is one line."""


class CheckpointMismatchError(CheckpointError):
    """The checkpoint's tree or leaf shapes differ from the template's: the run was saved with
    other network settings. Not corruption, so :meth:`Checkpointer.restore_latest` does not fall
    back to an older checkpoint on it."""


def crc32(array: np.ndarray) -> int:
    return zlib.crc32(memoryview(np.ascontiguousarray(array)).cast("B")) & 0xFFFFFFFF


def describe(array: np.ndarray) -> dict:
    """The manifest entry of one array: ``{"shape", "dtype", "crc32"}``."""
    return {"shape": list(array.shape), "dtype": str(array.dtype), "crc32": crc32(array)}


def short_reason(exc: BaseException, limit: int = 160) -> str:
    """One short line for an exception (orbax/tensorstore messages can span dozens of lines)."""
    text = str(exc).strip().splitlines()
    line = text[0].strip() if text else ""
    line = f"{type(exc).__name__}: {line}" if line else type(exc).__name__
    return line if len(line) <= limit else line[: limit - 3] + "..."


def leaf_paths(tree: Any) -> list[tuple[str, Any]]:
    """``[(keystr, leaf), ...]`` of a pytree, in flattening order."""
    return [(jax.tree_util.keystr(p), x) for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]]


# Test hook: called with a phase name at each point of a save ("begin", "replace_moved",
# "arrays_partial", "arrays_written", "committed"); tests set it to kill the process there.
_PHASE_HOOK: Callable[[str], None] | None = None


def _phase(name: str) -> None:
    if _PHASE_HOOK is not None:
        _PHASE_HOOK(name)


# -- the "arrays" item: flat dict of numpy arrays as .npy files ---------------------------------
class ArraysHandler(ocp.CheckpointHandler):
    """Writes ``{name: ndarray}`` as ``<i>.npy`` files and then ``index.json`` (name -> file)."""

    @classmethod
    def typestr(cls) -> str:
        return "haco_jax.checkpoint._ArraysHandler"  # the name in checkpoints written before the move

    def save(self, directory: epath.Path, args: ArraysSave) -> None:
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

    def restore(self, directory: epath.Path, args: ArraysRestore | None = None) -> dict:
        directory = epath.Path(directory)
        index = json.loads((directory / "index.json").read_text())
        out = {}
        for name, filename in index.items():
            with open(os.fspath(directory / filename), "rb") as f:
                out[name] = np.load(f, allow_pickle=False)
        return out

    def metadata(self, directory: epath.Path) -> None:
        return None


@ocp.args.register_with_handler(ArraysHandler, for_save=True)
@dataclasses.dataclass
class ArraysSave(ocp.args.CheckpointArgs):
    arrays: Mapping[str, np.ndarray]


@ocp.args.register_with_handler(ArraysHandler, for_restore=True)
@dataclasses.dataclass
class ArraysRestore(ocp.args.CheckpointArgs):
    pass


@contextlib.contextmanager
def quiet_closed_loop():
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


# -- the "manifest" item ------------------------------------------------------------------------
def build_manifest(host_state: Any, host_arrays: Mapping[str, np.ndarray]) -> dict:
    """The manifest of a host (numpy) state pytree and a flat array dict."""
    return {
        "format": MANIFEST_FORMAT,
        "state": {path: describe(x) for path, x in leaf_paths(host_state)},
        "arrays": {name: describe(x) for name, x in host_arrays.items()},
    }


def read_manifest(directory: str, step: int) -> dict:
    """The manifest of checkpoint ``step`` under ``directory``; :class:`CheckpointError` when it
    is missing, unreadable or of another format."""
    path = os.path.join(directory, str(step), "manifest", "metadata")
    try:
        with open(path) as f:
            manifest = json.load(f)
        if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
            raise ValueError("unknown manifest format")
        return manifest
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {step} is unreadable (manifest/metadata is missing)") from None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint {step} is unreadable (manifest: {short_reason(e)})") from None


def check_shapes(directory: str, step: int, manifest: dict, template: Any) -> None:
    """:class:`CheckpointMismatchError` unless the manifest's state leaves are exactly the
    template's, with the same shapes."""
    saved = manifest.get("state") or {}
    expected = leaf_paths(template)
    hint = "the run was made with other network settings"
    for path, leaf in expected:
        shape = tuple(np.shape(leaf))
        if path not in saved:
            raise CheckpointMismatchError(
                f"checkpoint {step} under {directory} does not fit this config "
                f"({hint}): it has no leaf state{path} (shape {shape} here)"
            )
        if tuple(saved[path]["shape"]) != shape:
            raise CheckpointMismatchError(
                f"checkpoint {step} under {directory} does not fit this config "
                f"({hint}): state{path} has shape {tuple(saved[path]['shape'])} there, "
                f"{shape} here"
            )
    extra = sorted(set(saved) - {p for p, _ in expected})
    if extra:
        raise CheckpointMismatchError(
            f"checkpoint {step} under {directory} does not fit this config ({hint}): "
            f"it has leaf state{extra[0]} that this config lacks"
        )


def verify_restored(step: int, manifest: dict, host_state: Any, arrays: Mapping[str, np.ndarray]) -> None:
    """:class:`CheckpointError` when a restored state leaf (of the saved dtype) or array differs
    from its manifest entry, or the array names differ from the manifest's."""
    for path, leaf in leaf_paths(host_state):
        saved = manifest["state"][path]
        if str(leaf.dtype) == saved["dtype"] and describe(leaf) != saved:
            raise CheckpointError(f"checkpoint {step} is unreadable (state{path} differs from its manifest)")
    saved_arrays = manifest.get("arrays") or {}
    if set(arrays) != set(saved_arrays):
        raise CheckpointError(f"checkpoint {step} is unreadable (the arrays differ from the manifest)")
    for name, value in arrays.items():
        if describe(value) != saved_arrays[name]:
            raise CheckpointError(f"checkpoint {step} is unreadable (array {name!r} differs from its manifest)")


# -- step folders: tidying after a killed save, setting a corrupt step aside ---------------------
def backup_path(directory: str, step: int) -> str:
    return os.path.join(directory, f"{BACKUP_PREFIX}{step}{BACKUP_SUFFIX}")


def remove_tmp_folders(directory: str) -> None:
    """Delete the uncommitted folders of saves that were killed (never listed as steps)."""
    for name in os.listdir(directory):
        head, sep, _ = name.partition(TMP_MARK)
        if sep and head.isdigit():
            shutil.rmtree(os.path.join(directory, name), ignore_errors=True)


def recover_backups(directory: str) -> None:
    """A re-save of step N killed before its commit left ``replaced-N.bak`` and no ``N``:
    put the old checkpoint back. With both present the re-save committed: drop the copy."""
    for name in os.listdir(directory):
        if not (name.startswith(BACKUP_PREFIX) and name.endswith(BACKUP_SUFFIX)):
            continue
        step = name[len(BACKUP_PREFIX) : -len(BACKUP_SUFFIX)]
        backup, final = os.path.join(directory, name), os.path.join(directory, step)
        if not step.isdigit():
            continue
        if os.path.exists(final):
            shutil.rmtree(backup, ignore_errors=True)
        else:
            os.rename(backup, final)


def set_aside(directory: str, step: int) -> None:
    """Rename a corrupt step folder to ``corrupt-<step>[-k]`` (not a step for orbax): later
    saves, the keep-last-N clean-up and restores no longer see it; it is kept to inspect."""
    source = os.path.join(directory, str(step))
    target, k = os.path.join(directory, f"corrupt-{step}"), 1
    while os.path.exists(target):
        target, k = os.path.join(directory, f"corrupt-{step}-{k}"), k + 1
    try:
        os.rename(source, target)
    except OSError:
        pass
