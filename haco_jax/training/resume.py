"""Checkpoint and resume of a :class:`~haco_jax.loop.Trainer` run.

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

import dataclasses
import shlex

import jax
import numpy as np

from haco_jax.buffer import ReplayBuffer
from haco_jax.config import METHODS
from haco_jax.runs.checkpoint import Checkpointer, CheckpointError, CheckpointMismatchError
from haco_jax.runs.folder import POLICY_FILE
from haco_jax.training.loop_state import Counters, EpisodeStart, LoopState

PREFETCH = "prefetch"  # the arrays entry of the prefetched update block's buffer rows
BUFFER_PREFIX = "buffer/"


class ResumeError(RuntimeError):
    """A run that cannot be resumed as asked (one-line message)."""


def checkpointer(trainer) -> Checkpointer:
    return Checkpointer(trainer.run_dir.file("checkpoints"), trainer.config.run.keep_checkpoints)


def episode_start(trainer, seed: int) -> EpisodeStart:
    """The snapshot of the episode that has just begun (after ``env.reset`` and ``gate.reset``)."""
    gate = trainer.gate
    replayable = bool(getattr(gate, "replayable", False)) and not trainer.config.run.realtime
    return EpisodeStart(
        seed=seed,
        start_row=trainer.buffer.total_added,
        counters=dataclasses.asdict(trainer.counters),
        gate=gate.state_dict() if replayable else None,
    )


def save_checkpoint(trainer) -> None:
    """Checkpoint the train state, buffer, RNGs, counters and the episode-start snapshot."""
    loop = LoopState(
        counters=dataclasses.asdict(trainer.counters),
        episode=dataclasses.asdict(trainer.episode_start) if trainer.episode_start else {},
        act_key=np.asarray(trainer.act_key).tolist(),
        sample_rng=trainer.schedule.sample_rng.bit_generator.state,
        pending_updates=trainer.schedule.pending_updates,
        metrics_rows=trainer.run_dir.metrics_rows,
        last_update_metrics=trainer.last_update_metrics,
        eval_history=trainer.evals.history,
        reports=trainer.evals.reports,
        wall_s=trainer.wall_seconds(),
    )
    # an offline learner's buffer is its demo file, reloaded on resume
    arrays = {} if trainer.learner.offline else trainer.buffer.state_arrays(prefix=BUFFER_PREFIX)
    if trainer.schedule.prefetched is not None:
        arrays[PREFETCH] = np.asarray(trainer.schedule.prefetched[0])
    ckpt = checkpointer(trainer)
    try:
        ckpt.save(trainer.progress_steps(), trainer.state, loop.to_dict(), arrays)
    finally:
        ckpt.close()
    trainer.run_dir.flush()


NEW_FOLDER_HINT = "or start a new run folder (--run.name NEW)"


def refuse_incompatible(trainer, saved: dict) -> None:
    """Refuse (one line) a resume with another method or another network shape than the run's
    ``config.json`` (``saved``)."""
    new = trainer.config.to_dict()
    if saved.get("method", "haco") != new["method"]:
        raise ResumeError(
            f"{trainer.run_dir.path} was trained with method {saved.get('method', 'haco')!r}; "
            f"it cannot resume as {new['method']!r}: resume without --method {NEW_FOLDER_HINT}"
        )
    section = METHODS[new["method"]].section
    old_hidden = saved.get(section, {}).get("hidden_sizes")
    if old_hidden is not None and list(old_hidden) != list(new[section]["hidden_sizes"]):
        raise ResumeError(
            f"{trainer.run_dir.path} has {section}.hidden_sizes {tuple(old_hidden)}; "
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


def record_overrides(trainer, saved: dict) -> None:
    """Write the config in effect to ``config.json``, listing the settings that differ from the
    saved ones (``saved``) under ``"overrides"`` with the env step they take effect (printed too)."""
    new = trainer.config.to_dict()
    overrides = list(saved.get("overrides", []))
    changes = config_changes(saved, new)
    if changes:
        overrides.append({"env_step": trainer.counters.env_steps, "changes": changes})
        print(
            "resume: settings changed from the run's config.json (recorded there under 'overrides'): "
            + ", ".join(f"{k} {v[0]!r} -> {v[1]!r}" for k, v in changes.items())
        )
    trainer.run_dir.write_config({**new, **({"overrides": overrides} if overrides else {})})


def _plain(value):
    return list(value) if isinstance(value, tuple) else value


def resume(trainer) -> None:
    """Continue ``trainer``'s run from the newest intact checkpoint (see the module docstring):
    first everything in memory (settings checked, checkpoint restored, the current episode
    replayed), then, once nothing can refuse it any more, the run folder's files (``config.json``
    with its overrides, ``metrics.csv``, ``eval.json``, TensorBoard when ``run.tensorboard``)."""
    saved = trainer.run_dir.read_config()
    refuse_incompatible(trainer, saved)
    ckpt = checkpointer(trainer)
    try:
        if not ckpt.steps():  # stopped before its first save: nothing to keep
            print(f"resume: no checkpoint in {trainer.run_dir.path}; starting the run from its beginning")
            _open_outputs(trainer)
            trainer.run_dir.write_config(trainer.config.to_dict())
            trainer.run_dir.start_metrics()
            return
        try:
            step, trainer.state, meta, arrays = ckpt.restore_latest(trainer.state)
        except CheckpointMismatchError as err:
            raise ResumeError(str(err)) from None
        except CheckpointError as err:  # none intact: the run cannot continue
            raise ResumeError(
                f"{err}; the run cannot continue: start a new run folder (--run.name NEW); its "
                f"{POLICY_FILE} (if there) keeps the last saved policy (haco eval --policy)"
            ) from None
    finally:
        ckpt.close()
    loop = LoopState.from_dict(meta)
    if not trainer.learner.offline:  # offline: the demo buffer the trainer loaded
        buffer = ReplayBuffer.from_state_arrays(arrays, prefix=BUFFER_PREFIX)
        trainer.buffer = trainer.schedule.buffer = _grown(buffer, trainer.buffer.capacity)
    trainer.counters = Counters(**loop.counters)
    if PREFETCH in arrays:
        trainer.schedule.prefetched = trainer.schedule.draw(np.asarray(arrays[PREFETCH]))
    trainer.act_key = jax.numpy.asarray(np.asarray(loop.act_key, np.uint32))
    trainer.schedule.sample_rng.bit_generator.state = loop.sample_rng
    trainer.schedule.pending_updates = int(loop.pending_updates)
    trainer.last_update_metrics = dict(loop.last_update_metrics)
    trainer.evals.history = list(loop.eval_history)
    trainer.evals.reports = dict(loop.reports)
    trainer.set_elapsed(float(loop.wall_s))
    snapshot = EpisodeStart(**loop.episode) if loop.episode else None
    replay = (
        not trainer.learner.offline  # no episode to continue
        and snapshot is not None
        and snapshot.gate is not None
        and getattr(trainer.gate, "replayable", False)
    )
    if replay:
        try:
            _replay_episode(trainer, snapshot)
        except ResumeError as err:
            raise ResumeError(f"{err}; {how_to_continue(config_changes(saved, trainer.config.to_dict()))}") from None
    # accepted: now the files
    _open_outputs(trainer)
    record_overrides(trainer, saved)
    trainer.run_dir.truncate_metrics(int(loop.metrics_rows))
    trainer.evals.write()
    if not trainer.learner.offline and not replay:
        # a person's gate cannot be replayed: keep the data, record the cut episode, start afresh
        if trainer.counters.ep_steps:
            trainer.end_episode({"interrupted": True})
        trainer.begin_episode()


def _open_outputs(trainer) -> None:
    """Open what a resumed run writes as it goes (TensorBoard, when ``run.tensorboard``)."""
    if trainer.config.run.tensorboard and trainer.run_dir.tb is None:
        trainer.run_dir.open_tensorboard()


def _grown(buffer: ReplayBuffer, capacity: int) -> ReplayBuffer:
    """``buffer``, moved into a larger one when this run needs more rows than it was made with
    (``--run.total_steps`` raised on resume) and it has not wrapped around yet."""
    if capacity <= buffer.capacity or buffer.total_added > buffer.capacity:
        return buffer
    grown = ReplayBuffer(capacity, buffer.obs_dim, buffer.act_dim)
    if len(buffer):
        grown.add_batch(buffer.gather(np.arange(len(buffer))))
    return grown


def _replay_episode(trainer, snapshot: EpisodeStart) -> None:
    """Rebuild env and gate state mid-episode by replaying the stored steps."""
    saved = trainer.counters
    trainer.counters = Counters(**snapshot.counters)
    trainer.obs, _ = trainer.env.reset(seed=snapshot.seed)
    trainer.gate.reset(trainer.env)
    trainer.gate.load_state_dict(snapshot.gate)
    trainer.episode_start = snapshot
    buffer = trainer.buffer
    first, last = snapshot.start_row, buffer.total_added
    if last - first > buffer.capacity:
        raise ResumeError("the current episode is longer than the buffer; cannot replay it")
    for global_row in range(first, last):
        i = global_row % buffer.capacity
        stored = {k: v[i] for k, v in buffer.data.items()}
        if not np.allclose(stored["obs"], trainer.obs, atol=1e-6):
            raise ResumeError(f"resume replay diverged at buffer row {global_row}: observation differs")
        *_, decision = trainer.env_step(stored["agent_action"])
        if bool(decision.takeover) != bool(stored["takeover"]):
            raise ResumeError(f"resume replay diverged at buffer row {global_row}: takeover differs")
    # the replayed steps are already in the cumulative counters that were saved
    trainer.counters = dataclasses.replace(saved, **trainer.counters.episode_part())


__all__ = [
    "ResumeError",
    "save_checkpoint",
    "resume",
    "episode_start",
    "refuse_incompatible",
    "record_overrides",
    "config_changes",
    "how_to_continue",
    "checkpointer",
]
