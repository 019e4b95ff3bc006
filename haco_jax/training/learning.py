"""The learner's side of a run (:class:`Learning`): a learner, its train state, its buffer and the
update schedule over them.

The four change together: an update replaces the state, a resume replaces the buffer under the
schedule, a checkpoint holds them all. The trainer (:mod:`haco_jax.loop`) adds each env step's row
to :attr:`Learning.buffer` and runs the updates owed (:meth:`Learning.after_step`); in real-time
mode the learner thread (:mod:`haco_jax.training.realtime`) hands each update back through
:meth:`Learning.receive_update`. Only this class assigns its fields. Offline (CQL, BC:
``learner.offline``) the buffer holds the demonstrations: loaded again on resume, not checkpointed,
and the run counts update ticks instead of env steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from haco_jax.training import offline
from haco_jax.training import resume as resume_lib
from haco_jax.training.loop_state import Counters, LoopState
from haco_jax.training.schedule import make_scheduler


class Learning:
    """A learner with its train state, buffer and update schedule (see the module docstring).

    Args:
        learner: the method (:mod:`haco_jax.learners`).
        obs_dim, act_dim: the env's observation and action sizes.
        seed: the run's seed (the initial parameters, the schedule's sampling RNG).
        total_steps: the run's length (``learner.initial_buffer`` sizes the buffer from it).
    """

    def __init__(self, learner, obs_dim: int, act_dim: int, seed: int, total_steps: int):
        self.learner = learner
        self.state = learner.create(obs_dim, act_dim, seed=seed)
        self.buffer = learner.initial_buffer(obs_dim, act_dim, total_steps)
        self.schedule = make_scheduler(learner, self.buffer, seed)

    def warm_start(self, seed: int) -> None:
        """The learner's start before the first env step (``learner.warm_start``, e.g. BC on demos)."""
        self.state = self.learner.warm_start(self.state, seed)

    def act(self, obs, key) -> tuple[np.ndarray, Any]:
        """The training action (``(act_dim,)`` float32, in ``[-1, 1]``) for ``obs`` ``(obs_dim,)``
        and the next key."""
        action, key = self.learner.act(self.state, obs, key)
        return np.asarray(action, np.float32), key

    def policy(self):
        """The deterministic policy of the current state (what evaluations drive)."""
        return self.learner.policy(self.state)

    def diagnostics(self, since: int) -> dict:
        """The learner's diagnostics of the current state on the buffer rows added since row ``since``."""
        return self.learner.diagnostics(self.state, self.buffer, since)

    def after_step(self, step: int) -> int:
        """Run the updates owed after env step (offline: update tick) ``step``; returns how many ran."""
        self.state, done = self.schedule.after_step(self.state, step)
        return done

    def receive_update(self, state, metrics: dict) -> None:
        """The real-time learner thread's one place to hand back an update: the new state (an
        atomic reference swap: the actor picks it up next frame) and its metrics."""
        self.state = state
        self.schedule.metrics = metrics

    def progress(self, counters: Counters) -> int:
        """What ``run.total_steps`` counts: env steps; offline, update ticks (updates done + owed)."""
        if self.learner.offline:
            return counters.updates + self.schedule.pending_updates
        return counters.env_steps

    def summary(self, summary: dict) -> dict:
        """The run's ``summary`` (:func:`~haco_jax.training.loop_state.run_summary`) with the
        learner's side of it: offline, the demo buffer it trained on and no training violations."""
        if not self.learner.offline:
            return summary
        return offline.offline_summary(summary, self.learner.config.demos, len(self.buffer))

    def state_dict(self) -> dict:
        """The learner side's :class:`~haco_jax.training.loop_state.LoopState` fields (the update
        schedule's carry; the train state and the buffer travel as :meth:`checkpoint_arrays` and
        the checkpoint's state). :meth:`load_state_dict` puts them back."""
        return self.schedule.state_dict()

    def checkpoint_arrays(self) -> dict:
        """The arrays a checkpoint holds: the buffer's rows (not an offline learner's demo
        buffer) and the prefetched update block's row indices."""
        buffer = None if self.learner.offline else self.buffer
        return resume_lib.checkpoint_arrays(buffer, self.schedule.prefetched)

    def load_state_dict(self, state, saved: LoopState, arrays: dict) -> None:
        """Put back a checkpoint's train ``state``, its schedule carry (in ``saved``) and its
        ``arrays`` (the buffer, unless offline: the demo buffer loaded at start stays)."""
        self.state = state
        if not self.learner.offline:
            self.buffer = self.schedule.buffer = resume_lib.buffer_from_arrays(arrays, self.buffer.capacity)
        self.schedule.load_state_dict(saved, arrays.get(resume_lib.PREFETCH))
