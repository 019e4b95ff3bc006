"""Checkpoint and resume of a :class:`~haco_jax.loop.Trainer` run: the functions here take the
run folder, the config, the train state, the buffer and the loop's carry (a
:class:`~haco_jax.training.loop_state.LoopState`), never the trainer, and return what they
build; the trainer assigns its own fields (:meth:`~haco_jax.loop.Trainer.load_state_dict`) and
steps the replayed episode (:func:`replay_episode` checks it).

A checkpoint (``checkpoints/<step>/``, :class:`haco_jax.runs.checkpoint.Checkpointer`) holds, in one
atomic commit, the learner's train state, the replay buffer (and the prefetched update block's
row indices) as arrays, and the :class:`~haco_jax.training.loop_state.LoopState` as JSON: it is complete
or absent. Resuming picks the newest intact checkpoint (an unreadable newest one is skipped with
a one-line warning), truncates ``metrics.csv`` to the rows the checkpoint had seen, and replays
the current episode: the checkpoint holds the gate's ``state_dict`` at the episode's start, and
the episode's stored agent actions are stepped again through the env and the gate, so the run
continues exactly as an uninterrupted one would. A gate that cannot be replayed (a person)
keeps the data, writes the episode the interruption cut as a ``metrics.csv`` row of the steps it
had, and starts a fresh episode.

Resuming with other settings: another method, or another network shape, is refused in one line;
any other changed setting is applied and recorded in ``config.json`` under ``"overrides"`` with
the env step it took effect. A setting that changes the replayed episode (e.g. the gate's style)
makes the replay diverge, and the resume is refused. Every check (settings, checkpoint, replay)
is made before anything is written, so a refused resume leaves the run folder as it was, and
its message says how to go on: the old values, or a new run folder.
"""

from __future__ import annotations

import contextlib
import dataclasses
import shlex
from typing import Any, NamedTuple, Optional

import numpy as np

from haco_jax.buffer import ReplayBuffer
from haco_jax.config import METHODS
from haco_jax.runs.checkpoint import Checkpointer, CheckpointError, CheckpointMismatchError
from haco_jax.runs.folder import POLICY_FILE
from haco_jax.training import episode
from haco_jax.training.loop_state import Counters, EpisodeStart, LoopState

PREFETCH = "prefetch"  # the arrays entry of the prefetched update block's buffer rows
BUFFER_PREFIX = "buffer/"


class ResumeError(RuntimeError):
    """A run that cannot be resumed as asked (one-line message)."""


def checkpointer(run_dir, keep: int) -> Checkpointer:
    """The checkpoints of the run folder ``run_dir`` (a :class:`~haco_jax.runs.folder.RunDir`), ``keep`` kept."""
    return Checkpointer(run_dir.file("checkpoints"), keep)


def episode_start(seed: int, start_row: int, counters, gate, realtime: bool) -> EpisodeStart:
    """The snapshot of the episode that has just begun (after ``env.reset`` and ``gate.reset``):
    its scene ``seed``, the buffer's ``total_added`` (``start_row``), the counters and, when the
    gate can be replayed (not in real time), its state."""
    replayable = bool(getattr(gate, "replayable", False)) and not realtime
    return EpisodeStart(
        seed=seed,
        start_row=start_row,
        counters=dataclasses.asdict(counters),
        gate=gate.state_dict() if replayable else None,
    )


def checkpoint_arrays(buffer: Optional[ReplayBuffer], prefetched) -> dict:
    """A checkpoint's arrays: the ``buffer``'s rows (``None``: an offline learner's demo buffer,
    reloaded on resume, is not saved) and the ``prefetched`` update block's row indices."""
    arrays = {} if buffer is None else buffer.state_arrays(prefix=BUFFER_PREFIX)
    if prefetched is not None:
        arrays[PREFETCH] = np.asarray(prefetched[0])
    return arrays


def save_checkpoint(run_dir, keep: int, step: int, state: Any, carry: LoopState, arrays: dict) -> None:
    """Checkpoint ``state``, the loop's ``carry`` and ``arrays`` (the buffer's rows, the prefetched
    block) as checkpoint ``step`` of ``run_dir``, in one atomic commit; then flush the run's files."""
    ckpt = checkpointer(run_dir, keep)
    try:
        ckpt.save(step, state, carry.to_dict(), arrays)
    finally:
        ckpt.close()
    run_dir.flush()


class Restored(NamedTuple):
    """A checkpoint read back for a resume."""

    saved: dict  # the run's config.json
    step: int
    state: Any
    carry: LoopState
    arrays: dict


def restore(run_dir, config, template: Any) -> tuple[dict, Optional[Restored]]:
    """``(saved config.json, the newest intact checkpoint)`` of ``run_dir`` for a resume with
    ``config``; the checkpoint is ``None`` when the run stopped before its first save. Refuses (a
    one-line :class:`ResumeError`) another method or network shape, or no intact checkpoint."""
    saved = run_dir.read_config()
    refuse_incompatible(run_dir.path, saved, config.to_dict())
    ckpt = checkpointer(run_dir, config.run.keep_checkpoints)
    try:
        if not ckpt.steps():
            return saved, None
        try:
            step, state, meta, arrays = ckpt.restore_latest(template)
        except CheckpointMismatchError as err:
            raise ResumeError(str(err)) from None
        except CheckpointError as err:  # none intact: the run cannot continue
            raise ResumeError(
                f"{err}; the run cannot continue: start a new run folder (--run.name NEW); its "
                f"{POLICY_FILE} (if there) keeps the last saved policy (haco eval --policy)"
            ) from None
    finally:
        ckpt.close()
    return saved, Restored(saved, step, state, LoopState.from_dict(meta), arrays)


def buffer_from_arrays(arrays: dict, capacity: int) -> ReplayBuffer:
    """The replay buffer of a checkpoint's ``arrays``, grown to ``capacity`` rows when this run
    needs more than it was made with (``--run.total_steps`` raised on resume) and it has not
    wrapped around yet."""
    buffer = ReplayBuffer.from_state_arrays(arrays, prefix=BUFFER_PREFIX)
    if capacity <= buffer.capacity or buffer.total_added > buffer.capacity:
        return buffer
    grown = ReplayBuffer(capacity, buffer.obs_dim, buffer.act_dim)
    if len(buffer):
        grown.add_batch(buffer.gather(np.arange(len(buffer))))
    return grown


def open_outputs(run_dir, config) -> None:
    """Open what a run writes as it goes (TensorBoard, when ``run.tensorboard``)."""
    if config.run.tensorboard and run_dir.tb is None:
        run_dir.open_tensorboard()


def start_files(run_dir, config) -> None:
    """A run's first files: ``config.json`` and ``metrics.csv``'s header."""
    run_dir.write_config(config.to_dict())
    run_dir.start_metrics()


def start_afresh(run_dir, config) -> None:
    """A resume of a run that stopped before its first save: nothing to keep, it starts over."""
    print(f"resume: no checkpoint in {run_dir.path}; starting the run from its beginning")
    open_outputs(run_dir, config)
    start_files(run_dir, config)


def can_replay(snapshot: Optional[EpisodeStart], gate, offline: bool) -> bool:
    """Whether the episode a checkpoint cut (``snapshot``, its start) is replayed on resume: an
    online run whose ``gate`` is replayable and whose snapshot holds the gate's state."""
    return (
        not offline and snapshot is not None and snapshot.gate is not None and bool(getattr(gate, "replayable", False))
    )


def replay_episode(env, gate, buffer: ReplayBuffer, snapshot: EpisodeStart, counters: Counters) -> tuple:
    """Rebuild ``env`` and ``gate`` mid-episode: from the episode's start (``snapshot``: its
    scene, the gate's state, its first buffer row), step the stored agent actions of ``buffer``
    again (:func:`haco_jax.training.episode.step`), each row's observation and takeover checked
    against the stored ones (a divergence, or an episode longer than the buffer, is a
    :class:`ResumeError`). Returns ``(the current observation, counters)``: the run's cumulative
    ``counters`` (which hold the replayed steps already) with the replayed episode's part."""
    replayed = Counters(**snapshot.counters)
    obs = episode.reset(env, gate, snapshot.seed)
    gate.load_state_dict(snapshot.gate)
    first = snapshot.start_row
    if buffer.total_added - first > buffer.capacity:
        raise ResumeError("the current episode is longer than the buffer; cannot replay it")
    for row in range(first, buffer.total_added):
        stored = {k: v[row % buffer.capacity] for k, v in buffer.data.items()}
        if not np.allclose(stored["obs"], obs, atol=1e-6):
            raise ResumeError(f"resume replay diverged at buffer row {row}: observation differs")
        _, obs, *_, decision = episode.step(env, gate, obs, stored["agent_action"], replayed)
        if bool(decision.takeover) != bool(stored["takeover"]):
            raise ResumeError(f"resume replay diverged at buffer row {row}: takeover differs")
    return obs, dataclasses.replace(counters, **replayed.episode_part())


@contextlib.contextmanager
def how_to_continue_on_refusal(saved: dict, new: dict):
    """A :class:`ResumeError` raised inside ends with how to go on (:func:`how_to_continue`
    with the settings of the config dict ``new`` that differ from the run's ``saved`` ones)."""
    try:
        yield
    except ResumeError as err:
        raise ResumeError(f"{err}; {how_to_continue(config_changes(saved, new))}") from None


def accept(run_dir, config, saved: dict, env_steps: int, metrics_rows: int) -> None:
    """A resume nothing can refuse any more: open the outputs, write ``config.json`` with its
    overrides (:func:`record_overrides`) and cut ``metrics.csv`` to the checkpoint's rows."""
    open_outputs(run_dir, config)
    record_overrides(run_dir, saved, config.to_dict(), env_steps)
    run_dir.truncate_metrics(int(metrics_rows))


NEW_FOLDER_HINT = "or start a new run folder (--run.name NEW)"


def refuse_incompatible(path: str, saved: dict, new: dict) -> None:
    """Refuse (one line) a resume of the run folder ``path`` with the config dict ``new`` when its
    method or network shape differs from the run's ``config.json`` (``saved``)."""
    if saved.get("method", "haco") != new["method"]:
        raise ResumeError(
            f"{path} was trained with method {saved.get('method', 'haco')!r}; "
            f"it cannot resume as {new['method']!r}: resume without --method {NEW_FOLDER_HINT}"
        )
    section = METHODS[new["method"]].section
    old_hidden = saved.get(section, {}).get("hidden_sizes")
    if old_hidden is not None and list(old_hidden) != list(new[section]["hidden_sizes"]):
        raise ResumeError(
            f"{path} has {section}.hidden_sizes {tuple(old_hidden)}; "
            f"it cannot resume with {tuple(new[section]['hidden_sizes'])}: resume without "
            f"--{section}.hidden_sizes {NEW_FOLDER_HINT}"
        )


def config_changes(saved: dict, new: dict) -> dict[str, list]:
    """``{"section.field": [saved value, new value]}`` of every setting of the config dict
    ``new`` that differs from the run's ``config.json`` dict ``saved`` (tuples compare as lists)."""
    changes = {}
    for name, values in new.items():
        if not isinstance(values, dict):
            continue
        for key, value in values.items():
            before = saved.get(name, {}).get(key, value)
            if _plain(before) != _plain(value):
                changes[f"{name}.{key}"] = [before, value]
    return changes


def flag_value(value) -> str:
    """``value`` as a ``--section.field`` flag takes it: ``true/false``, ``none``, ``a,b``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    if isinstance(value, (list, tuple)):
        return ",".join(flag_value(v) for v in value)
    return str(value)


def how_to_continue(changes: dict) -> str:
    """The end of a refused resume's message: resume with the old values of ``changes``
    (:func:`config_changes`), or start a new run folder."""
    if not changes:
        return f"the run cannot continue exactly with this code; {NEW_FOLDER_HINT[3:]}"
    listed = ", ".join(f"{k} {v[0]!r} -> {v[1]!r}" for k, v in changes.items())
    old = " ".join(f"--{k} {shlex.quote(flag_value(v[0]))}" for k, v in changes.items())
    return f"changed: {listed}; resume with the old values ({old}) {NEW_FOLDER_HINT}"


def record_overrides(run_dir, saved: dict, new: dict, env_steps: int) -> None:
    """Write the config in effect (the dict ``new``) to ``config.json``, listing the settings that
    differ from the saved ones (``saved``) under ``"overrides"`` with the env step they take
    effect, ``env_steps`` (printed too)."""
    overrides = list(saved.get("overrides", []))
    changes = config_changes(saved, new)
    if changes:
        overrides.append({"env_step": env_steps, "changes": changes})
        print(
            "resume: settings changed from the run's config.json (recorded there under 'overrides'): "
            + ", ".join(f"{k} {v[0]!r} -> {v[1]!r}" for k, v in changes.items())
        )
    run_dir.write_config({**new, **({"overrides": overrides} if overrides else {})})


def _plain(value):
    return list(value) if isinstance(value, tuple) else value


__all__ = [
    "ResumeError",
    "Restored",
    "accept",
    "buffer_from_arrays",
    "can_replay",
    "checkpoint_arrays",
    "checkpointer",
    "config_changes",
    "episode_start",
    "how_to_continue",
    "how_to_continue_on_refusal",
    "open_outputs",
    "record_overrides",
    "refuse_incompatible",
    "replay_episode",
    "restore",
    "save_checkpoint",
    "start_afresh",
    "start_files",
]
