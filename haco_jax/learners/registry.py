"""The only file that names every learner: :data:`LEARNERS` pairs each row of
:data:`haco_jax.config.METHODS` with its :class:`~haco_jax.learners.base.Learner`, and
:func:`make_learner` picks the learner of an :class:`~haco_jax.config.ExperimentConfig`."""

from __future__ import annotations

from haco_jax.config import METHODS
from haco_jax.learners.base import Learner
from haco_jax.learners.bc import BCLearner
from haco_jax.learners.cpo_learner import CPOLearner
from haco_jax.learners.cql import CQLLearner
from haco_jax.learners.gail import GAILLearner
from haco_jax.learners.haco import HACOLearner
from haco_jax.learners.hil import HGDAggerLearner, IWRLearner
from haco_jax.learners.ppo import PPOLagLearner, PPORSLearner
from haco_jax.learners.pvp import PVPLearner
from haco_jax.learners.sac import SACLearner
from haco_jax.learners.sac_lag import SACLagLearner

LEARNERS: dict[str, type[Learner]] = {
    "haco": HACOLearner,
    "sac-rs": SACLearner,
    "hg-dagger": HGDAggerLearner,
    "iwr": IWRLearner,
    "ppo-rs": PPORSLearner,
    "ppo-lag": PPOLagLearner,
    "sac-lag": SACLagLearner,
    "cql": CQLLearner,
    "gail": GAILLearner,
    "cpo": CPOLearner,
    "pvp": PVPLearner,
    "bc": BCLearner,
}
assert set(LEARNERS) == set(METHODS), "config.METHODS and learners.LEARNERS must name the same methods"


def make_learner(config) -> Learner:
    """The learner of an :class:`~haco_jax.config.ExperimentConfig` (``config.method``)."""
    return LEARNERS[config.method](config.learner)
