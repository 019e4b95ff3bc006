"""The learning methods, one file each: its train state, pure step, jitted update and, at the
bottom, its :class:`~haco_jax.learners.base.Learner` (the protocol the one trainer drives).

HACO (:mod:`~haco_jax.learners.haco`) and the paper's Table 1 baselines on HACO's networks,
buffer, loop and evaluation: SAC-RS (:mod:`~haco_jax.learners.sac`), SAC-Lag
(:mod:`~haco_jax.learners.sac_lag`), PPO-RS and PPO-Lag (:mod:`~haco_jax.learners.ppo` on
:mod:`~haco_jax.learners.on_policy`), CPO (:mod:`~haco_jax.learners.cpo_learner` on
:mod:`~haco_jax.learners.cpo` and :mod:`~haco_jax.learners.trust_region`), HG-DAgger and IWR
(:mod:`~haco_jax.learners.hil`), GAIL (:mod:`~haco_jax.learners.gail`), CQL
(:mod:`~haco_jax.learners.cql`), BC (:mod:`~haco_jax.learners.bc`) and PVP
(:mod:`~haco_jax.learners.pvp`). Every one is a ``haco train --method``; only
:mod:`~haco_jax.learners.registry` names them all. A learner knows batches, not the simulator,
the human or the disk.

This package face re-exports the protocol and the registry (``from haco_jax.learners import
make_learner``).
"""

from haco_jax.learners.base import Learner, OfflineLearner, Pure
from haco_jax.learners.registry import LEARNERS, make_learner

__all__ = ["LEARNERS", "Learner", "OfflineLearner", "Pure", "make_learner"]
