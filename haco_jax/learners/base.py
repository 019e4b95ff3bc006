"""The learner protocol: what the one trainer (:mod:`haco_jax.loop`) needs from a method.

A :class:`Learner` wraps one method's pure functions around its config:

* ``create(obs_dim, act_dim, seed) -> state``: a fresh, immutable train state (a pytree of flax
  ``TrainState``s);
* ``update(state, batch) -> (state, metrics)``: one jitted gradient step on a batch dict of
  ``(B, ...)`` arrays (:attr:`batch_keys`); ``update_many(state, batches)``: ``K`` steps in one
  ``lax.scan`` over ``(K, B, ...)`` arrays;
* ``act(state, obs, key, deterministic=False) -> (action, key)``: the tanh-Gaussian policy's
  action for ``(O,)`` or ``(N, O)`` observations (every learner has HACO's actor);
  :meth:`policy` is the deterministic policy ``obs -> action`` used by evaluation.

plus the update schedule read from its config (``batch_size``, ``learning_starts``,
``updates_per_step``, ``update_block``, ``takeover_fraction``), the metric columns it logs
(:attr:`metric_keys`), whether a human gate drives its data (:attr:`needs_human`) and whether it
learns offline from a demo buffer without stepping the env (:attr:`offline`, :meth:`initial_buffer`;
the trainer's offline loop is :mod:`haco_jax.training.offline`).
Each method's module ends with its :class:`Learner` subclass; :func:`haco_jax.learners.registry.make_learner`
picks the learner of an :class:`~haco_jax.config.ExperimentConfig`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar, Mapping

import numpy as np

from haco_jax import train_state
from haco_jax.buffer import ReplayBuffer, load_demos


@dataclasses.dataclass(frozen=True)
class Pure:
    """A method's pure functions: ``create(config, obs_dim, act_dim, seed) -> state``,
    ``update(state, batch) -> (state, metrics)``, ``update_many(state, batches)`` and the
    buffer fields of its batches (``batch_keys``)."""

    create: Callable
    update: Callable
    update_many: Callable
    batch_keys: tuple[str, ...]


class Learner:
    """One learning method around its config (see the module docstring). Its pure functions
    are :attr:`pure`, from the method's module: ``create(config, obs_dim, act_dim, seed)``,
    ``update(state, batch)``, ``update_many(state, batches)`` and ``BATCH_KEYS``."""

    method: ClassVar[str]
    needs_human: ClassVar[bool]
    on_policy: ClassVar[bool] = False  # True: one update per rollout (haco_jax.training.schedule.OnPolicyScheduler)
    pure: ClassVar[Pure]
    metric_keys: ClassVar[tuple[str, ...]]
    offline: ClassVar[bool] = False

    def __init__(self, config: Any):
        self.config = config

    # the pure functions -----------------------------------------------------------------
    @property
    def batch_keys(self) -> tuple[str, ...]:
        return self.pure.batch_keys

    def create(self, obs_dim: int, act_dim: int, seed: int) -> Any:
        return self.pure.create(self.config, obs_dim, act_dim, seed)

    def warm_start(self, state: Any, seed: int) -> Any:
        """A fresh run's first state from :meth:`create`'s (a resumed run's comes from its
        checkpoint and skips this): unchanged here; HG-DAgger / IWR warm up on demos."""
        return state

    def update(self, state: Any, batch: Mapping[str, Any]) -> tuple[Any, dict]:
        return self.pure.update(state, batch)

    def update_many(self, state: Any, batches: Mapping[str, Any]) -> tuple[Any, dict]:
        return self.pure.update_many(state, batches)

    def act(self, state: Any, obs, key, deterministic: bool = False):
        """The tanh-Gaussian's action; its mode when ``deterministic`` or when the config's
        ``training_action`` (HACO, HG-DAgger, IWR) is ``"mode"``."""
        mode = deterministic or getattr(self.config, "training_action", "sample") == "mode"
        return train_state.act(state, obs, key, mode)

    def policy(self, state: Any):
        """The deterministic policy ``obs (O,) -> action (A,)`` (numpy) of ``state``."""
        from haco_jax.evaluation.rollout import haco_policy

        return haco_policy(state)

    def initial_buffer(self, obs_dim: int, act_dim: int, total_steps: int) -> ReplayBuffer:
        """The buffer a run starts with: empty, ``min(buffer_capacity, total_steps + 1)`` rows."""
        return ReplayBuffer(min(self.config.buffer_capacity, total_steps + 1), obs_dim, act_dim)

    def diagnostics(self, state: Any, buffer, since_row: int) -> dict:
        """Extra evaluation entries from the buffer rows added since ``since_row`` (none)."""
        return {}

    # the update schedule ----------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.config.batch_size

    @property
    def learning_starts(self) -> int:
        return self.config.learning_starts

    @property
    def updates_per_step(self) -> int:
        return self.config.updates_per_step

    @property
    def update_block(self) -> int:
        return self.config.update_block

    @property
    def takeover_fraction(self) -> float:
        return float(getattr(self.config, "takeover_fraction", 0.0))

    def gather(self, buffer, indices: np.ndarray) -> dict:
        """The batch (:attr:`batch_keys`) of the buffer rows at ``indices`` (``(B,)`` or ``(K, B)``):
        the stored fields here; PVP adds a column computed from the buffer."""
        return buffer.gather(indices, self.batch_keys)

    def sample_indices(self, buffer, rng: np.random.Generator) -> np.ndarray:
        """Buffer rows of one update block: ``(B,)`` for ``update_block`` 1, else ``(K, B)``."""
        if self.update_block == 1:
            return buffer.sample_indices(self.batch_size, rng, self.takeover_fraction)
        return buffer.sample_many_indices(self.update_block, self.batch_size, rng, self.takeover_fraction)


class OfflineLearner(Learner):
    """A learner on the demo buffer ``config.demos`` alone, without env steps (the trainer's
    offline mode, :mod:`haco_jax.training.offline`)."""

    needs_human = False
    offline = True

    def __init__(self, config):
        config.check_selected()  # a demo path is named (before the trainer makes a run folder)
        super().__init__(config)

    def initial_buffer(self, obs_dim, act_dim, total_steps):
        """The demonstrations of ``config.demos`` (:func:`haco_jax.buffer.load_demos`)."""
        return load_demos(self.config.demos, obs_dim, act_dim, flag=f"--{self.method}.demos")
