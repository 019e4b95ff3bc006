"""When the trainer updates the learner, on which rows (:class:`UpdateScheduler`, off-policy;
:class:`OnPolicyScheduler`, on-policy; :func:`make_scheduler` picks the learner's).

After ``learning_starts`` env steps, ``updates_per_step`` updates per env step, in blocks of
``update_block`` (``K``): one jitted ``update_many`` (a ``lax.scan`` over ``K`` batches) every
``K / updates_per_step`` env steps, or one ``update`` when ``K`` is 1. The ``K`` batches of a
block are drawn (row indices from the buffer, :meth:`~haco_jax.learners.Learner.sample_indices`)
right after the previous block is dispatched, so with async dispatch they are gathered while it
runs; they miss the transitions of the last ``K`` env steps.
"""

from __future__ import annotations

from typing import Any, Optional

import jax
import numpy as np


def last_values(metrics: dict) -> dict:
    """Update metrics (device arrays, ``()`` or ``(K,)`` for a block) as floats of the last update."""
    host = jax.device_get(metrics)
    return {k: float(np.asarray(v).reshape(-1)[-1]) for k, v in host.items()}


class UpdateScheduler:
    """The update schedule's carry: the sampling RNG, updates owed, the prefetched block."""

    def __init__(self, learner, buffer, seed: int):
        self.learner = learner
        self.buffer = buffer
        self.sample_rng = np.random.default_rng([seed, 1])
        self.pending_updates = 0
        self.prefetched: Optional[tuple[np.ndarray, dict]] = None  # (row indices, device batch)
        self.metrics: Optional[dict] = None  # the last update's metrics (device arrays)

    def after_step(self, state: Any, env_steps: int) -> tuple[Any, int]:
        """Run the updates owed after env step ``env_steps``; returns ``(state, updates run)``."""
        learner = self.learner
        if env_steps < learner.learning_starts:
            return state, 0
        self.pending_updates += learner.updates_per_step
        block, done = learner.update_block, 0
        while self.pending_updates >= block:
            _, batches = self.prefetched if self.prefetched is not None else self.draw()
            update = learner.update if block == 1 else learner.update_many
            state, self.metrics = update(state, batches)
            self.prefetched = self.draw()  # with async dispatch: while this block runs
            self.pending_updates -= block
            done += block
        return state, done

    def draw(self, indices: Optional[np.ndarray] = None) -> tuple[np.ndarray, dict]:
        """Row indices and device arrays of one block: ``(B,)`` for ``update_block`` 1, else
        ``(K, B)``. Given ``indices`` (a resumed checkpoint's prefetched block), only gathers."""
        if indices is None:
            indices = self.learner.sample_indices(self.buffer, self.sample_rng)
        return indices, jax.device_put(self.learner.gather(self.buffer, indices))

    def last_metrics(self) -> dict:
        """The learner's :attr:`~haco_jax.learners.Learner.metric_keys` of the last update, as
        floats (the last of a block)."""
        if self.metrics is None:
            return {}
        return last_values({k: self.metrics[k] for k in self.learner.metric_keys if k in self.metrics})

    def state_dict(self) -> dict:
        """The schedule's :class:`~haco_jax.training.loop_state.LoopState` fields (the prefetched
        block travels as a checkpoint array: :attr:`prefetched`'s row indices)."""
        return {"sample_rng": self.sample_rng.bit_generator.state, "pending_updates": self.pending_updates}

    def load_state_dict(self, saved, prefetched_rows: Optional[np.ndarray] = None) -> None:
        """Put back a checkpoint's schedule carry: ``saved`` (a ``LoopState``) and the prefetched
        block's row indices (gathered again from :attr:`buffer`)."""
        if prefetched_rows is not None:
            self.prefetched = self.draw(np.asarray(prefetched_rows))
        self.sample_rng.bit_generator.state = saved.sample_rng
        self.pending_updates = int(saved.pending_updates)


class OnPolicyScheduler:
    """The on-policy schedule: after every ``learner.rollout_length`` (``T``) env steps, one
    ``update`` on exactly the rows of those ``T`` steps, in time order (gathered at that moment:
    no prefetch, so no row of an older policy and none missing). The update's randomness lives in
    the train state, so a checkpoint needs no carry here: ``sample_rng``, ``pending_updates`` and
    ``prefetched`` exist for the checkpoint layout (:mod:`haco_jax.training.resume`) and stay unused."""

    def __init__(self, learner, buffer, seed: int):
        self.learner = learner
        self.buffer = buffer
        self.sample_rng = np.random.default_rng([seed, 1])
        self.pending_updates = 0
        self.prefetched = None
        self.metrics: Optional[dict] = None

    def rollout_rows(self) -> np.ndarray:
        """Ring positions ``(T,)`` of the last ``T`` rows added, oldest first."""
        length, buffer = self.learner.rollout_length, self.buffer
        if buffer.total_added < length or buffer.capacity < length:
            raise RuntimeError(
                f"an on-policy update needs the last {length} rows; the buffer has added {buffer.total_added} "
                f"and holds {buffer.capacity}"
            )
        return np.arange(buffer.total_added - length, buffer.total_added) % buffer.capacity

    def after_step(self, state: Any, env_steps: int) -> tuple[Any, int]:
        """The update owed after env step ``env_steps`` (one at each rollout boundary)."""
        if env_steps == 0 or env_steps % self.learner.rollout_length:
            return state, 0
        rows = self.buffer.gather(self.rollout_rows(), self.learner.batch_keys)
        state, self.metrics = self.learner.update(state, jax.device_put(rows))
        return state, 1

    last_metrics = UpdateScheduler.last_metrics
    state_dict = UpdateScheduler.state_dict
    load_state_dict = UpdateScheduler.load_state_dict


def make_scheduler(learner, buffer, seed: int):
    """The schedule of ``learner``: :class:`OnPolicyScheduler` when it is ``on_policy``."""
    cls = OnPolicyScheduler if getattr(learner, "on_policy", False) else UpdateScheduler
    return cls(learner, buffer, seed)
