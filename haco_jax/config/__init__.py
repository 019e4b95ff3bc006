"""Every knob of a run: the single source of truth for every hyper-parameter. Nothing here imports
the rest of the package (or JAX, but lazily to detect the matmul dtype), so ``haco --help`` and
the flag checks stay fast.

This package face re-exports the config classes (``from haco_jax.config import HACOConfig``);
they live by job:

* :mod:`haco_jax.config.experiment`: :class:`RunConfig`, the one :data:`METHODS` table and
  :class:`ExperimentConfig`;
* the learners' hyper-parameters by family (defaults are the paper's values, appendix tables, or,
  where the paper is silent or ambiguous, the authors' public release, marked *official* in
  ``docs/design.md`` §3): :mod:`~haco_jax.config.haco` (:class:`HACOConfig`),
  :mod:`~haco_jax.config.sac` (:class:`SACConfig`, :class:`SACLagConfig`, :class:`CQLConfig`),
  :mod:`~haco_jax.config.imitation` (:class:`BCConfig`, :class:`ILConfig`, :class:`GAILConfig`),
  :mod:`~haco_jax.config.on_policy` (:class:`PPOConfig`, :class:`CPOConfig`),
  :mod:`~haco_jax.config.pvp` (:class:`PVPConfig`) and :mod:`~haco_jax.config.common` (the
  choice values, the matmul-dtype helpers, :func:`to_dict`, the shared checks);
* :mod:`~haco_jax.config.env` (:class:`EnvConfig`), :mod:`~haco_jax.config.gate`
  (:class:`GateConfig`) and :mod:`~haco_jax.config.presets` (the simulated human's styles);
* :mod:`~haco_jax.config.flags` and :mod:`~haco_jax.config.flag_help`: ``--<section>.<field>``
  flags and their help lines; :mod:`~haco_jax.config.validation`: the validators.

Each family module holds the ``CHOICES`` of its own classes (what
:func:`haco_jax.config.validation.field_choices` reads); :data:`CHOICES` here is their union.
"""

from __future__ import annotations

from haco_jax.config import haco, imitation, on_policy, pvp, sac
from haco_jax.config.common import (
    AGGREGATIONS,
    BC_LOSSES,
    COST_FNS,
    GAIL_REWARDS,
    MATMUL_DTYPES,
    TD_LOSSES,
    deferred_matmul_dtype,
    detect_matmul_dtype,
    resolve_matmul_dtype,
    to_dict,
)
from haco_jax.config.env import EnvConfig
from haco_jax.config.experiment import METHODS, ExperimentConfig, Method, RunConfig, resolve_matmul_dtypes
from haco_jax.config.gate import GateConfig
from haco_jax.config.haco import HACOConfig
from haco_jax.config.imitation import BCConfig, GAILConfig, ILConfig
from haco_jax.config.on_policy import CPOConfig, PPOConfig
from haco_jax.config.pvp import PVPConfig
from haco_jax.config.sac import CQLConfig, SACConfig, SACLagConfig

#: The allowed values of every choice field, by class and field (checked in ``__post_init__``;
#: ``haco --help`` prints them).
CHOICES: dict[str, dict[str, tuple]] = {
    **haco.CHOICES,
    **sac.CHOICES,
    **imitation.CHOICES,
    **on_policy.CHOICES,
    **pvp.CHOICES,
}

__all__ = [
    "AGGREGATIONS",
    "BC_LOSSES",
    "CHOICES",
    "COST_FNS",
    "GAIL_REWARDS",
    "MATMUL_DTYPES",
    "METHODS",
    "TD_LOSSES",
    "BCConfig",
    "CPOConfig",
    "CQLConfig",
    "EnvConfig",
    "ExperimentConfig",
    "GAILConfig",
    "GateConfig",
    "HACOConfig",
    "ILConfig",
    "Method",
    "PPOConfig",
    "PVPConfig",
    "RunConfig",
    "SACConfig",
    "SACLagConfig",
    "deferred_matmul_dtype",
    "detect_matmul_dtype",
    "resolve_matmul_dtype",
    "resolve_matmul_dtypes",
    "to_dict",
]
