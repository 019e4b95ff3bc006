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
the trainer's offline loop is :mod:`haco_jax.offline`).
:func:`make_learner` picks the learner of an :class:`~haco_jax.config.ExperimentConfig`.
"""

from __future__ import annotations

import os
from types import ModuleType
from typing import Any, ClassVar, Mapping

import numpy as np

from haco_jax import train_state as ts
from haco_jax.baselines import bc, cpo_learner, cql, gail, hil, ppo, pvp, sac, sac_lag
from haco_jax.buffer import ReplayBuffer, load_demos
from haco_jax.config import METHODS


class Learner:
    """One learning method around its config (see the module docstring). Its pure functions
    come from :attr:`impl`, the method's module: ``create(config, obs_dim, act_dim, seed)``,
    ``update(state, batch)``, ``update_many(state, batches)`` and ``BATCH_KEYS``."""

    method: ClassVar[str]
    needs_human: ClassVar[bool]
    on_policy: ClassVar[bool] = False  # True: one update per rollout (haco_jax.schedule.OnPolicyScheduler)
    impl: ClassVar[ModuleType]
    metric_keys: ClassVar[tuple[str, ...]]
    offline: ClassVar[bool] = False

    def __init__(self, config: Any):
        self.config = config

    # the pure functions -----------------------------------------------------------------
    @property
    def batch_keys(self) -> tuple[str, ...]:
        return self.impl.BATCH_KEYS

    def create(self, obs_dim: int, act_dim: int, seed: int) -> Any:
        return self.impl.create(self.config, obs_dim, act_dim, seed)

    def warm_start(self, state: Any, seed: int) -> Any:
        """A fresh run's first state from :meth:`create`'s (a resumed run's comes from its
        checkpoint and skips this): unchanged here; HG-DAgger / IWR warm up on demos."""
        return state

    def update(self, state: Any, batch: Mapping[str, Any]) -> tuple[Any, dict]:
        return self.impl.update(state, batch)

    def update_many(self, state: Any, batches: Mapping[str, Any]) -> tuple[Any, dict]:
        return self.impl.update_many(state, batches)

    def act(self, state: Any, obs, key, deterministic: bool = False):
        return ts.act(state, obs, key, deterministic)

    def policy(self, state: Any):
        """The deterministic policy ``obs (O,) -> action (A,)`` (numpy) of ``state``."""
        from haco_jax.evaluate import haco_policy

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


class HACOLearner(Learner):
    """HACO (:mod:`haco_jax.train_state`, :mod:`haco_jax.losses`)."""

    method = "haco"
    needs_human = True
    impl = ts
    metric_keys = (
        "proxy_q/td_loss",
        "proxy_q/cql_loss",
        "proxy_q/human_minus_agent",
        "int_q/loss",
        "int_q/q_agent",
        "policy/loss",
        "policy/log_prob",
        "alpha/value",
        "proxy_q/q_behavior",
        "grad_norm/actor",
        "grad_norm/proxy_q",
        "grad_norm/int_q",  # pre-clip; with grad_clip_norm only
    )

    def diagnostics(self, state, buffer, since_row):
        """Q_int next to the Monte-Carlo discounted future intervention cost on the complete
        training episodes that ended since ``since_row`` (:mod:`haco_jax.diagnostics`)."""
        from haco_jax import diagnostics

        idx = diagnostics.recent_episode_indices(buffer, since_row)
        return diagnostics.intervention_q_diagnostics(state, buffer.gather(idx, diagnostics.DIAGNOSTIC_FIELDS))


class SACLearner(Learner):
    """SAC with reward shaping, the agent driving alone (:mod:`haco_jax.baselines.sac`)."""

    method = "sac-rs"
    needs_human = False
    impl = sac
    metric_keys = ("sac/q_loss", "sac/q", "policy/loss", "policy/log_prob", "alpha/value")


class SACLagLearner(Learner):
    """SAC-Lagrangian, the agent driving alone under a cost limit (:mod:`haco_jax.baselines.sac_lag`)."""

    method = "sac-lag"
    needs_human = False
    impl = sac_lag
    metric_keys = ("sac/q_loss", "sac/q", "cost_q/loss", "cost_q/q", "lagrange/lambda", "lagrange/violation",
                   "policy/loss", "policy/log_prob", "alpha/value")  # fmt: skip


class _OfflineLearner(Learner):
    """A learner on the demo buffer ``config.demos`` alone, without env steps (the trainer's
    offline mode, :mod:`haco_jax.offline`)."""

    needs_human = False
    offline = True

    def __init__(self, config):
        config.check_selected()  # a demo path is named (before the trainer makes a run folder)
        super().__init__(config)

    def initial_buffer(self, obs_dim, act_dim, total_steps):
        """The demonstrations of ``config.demos`` (:func:`haco_jax.buffer.load_demos`)."""
        return load_demos(self.config.demos, obs_dim, act_dim, flag=f"--{self.method}.demos")


class CQLLearner(_OfflineLearner):
    """CQL(H), offline on the demo buffer ``config.demos`` (:mod:`haco_jax.baselines.cql`)."""

    method = "cql"
    impl = cql
    metric_keys = ("cql/td_loss", "cql/conservative", "cql/q_data", "cql/soft_max", "cql/bc_phase", "policy/loss",
                   "policy/log_prob", "policy/data_nll", "alpha/value")  # fmt: skip


class BCLearner(_OfflineLearner):
    """Behaviour cloning, offline on the demo buffer ``config.demos`` (:mod:`haco_jax.baselines.bc`)."""

    method = "bc"
    impl = bc
    metric_keys = ("bc/loss", "bc/mse")


class _ImitationLearner(Learner):
    """Human-in-the-loop imitation on the takeovers (:mod:`haco_jax.baselines.hil`): BC of the
    executed actions, weighted by ``config.takeover_only``, on batches with
    ``config.takeover_fraction`` takeover rows (the base :meth:`Learner.sample_indices`).

    With ``config.warmup_demos`` (the paper's protocol): :meth:`warm_start` behaviour-clones the
    file's first ``warmup_rows`` rows for ``warmup_steps`` (:func:`hil.warm_up`; a fresh run
    only, a resume restores its checkpoint) and :meth:`initial_buffer` holds them before the
    run's own rows, their ``takeover`` flag :attr:`demos_as_takeover`."""

    needs_human = True
    impl = hil
    metric_keys = ("il/loss", "il/mse", "il/takeover_rows")
    demos_as_takeover: ClassVar[bool]

    def __init__(self, config):
        if config.warmup_demos and not os.path.isfile(config.warmup_demos):
            raise FileNotFoundError(
                f"--{self.method.replace('-', '_')}.warmup_demos {config.warmup_demos}: no such file"
            )
        super().__init__(config)
        self._warmup_rows = None

    def warmup_rows(self, obs_dim: int, act_dim: int):
        """The warm-up rows (every buffer field, ``(N, ...)`` arrays; loaded once), or ``None``
        without ``config.warmup_demos``. ``ValueError`` when the file holds fewer rows."""
        if not self.config.warmup_demos:
            return None
        if self._warmup_rows is None:
            flag = f"--{self.method.replace('-', '_')}.warmup_demos"
            demos, n = load_demos(self.config.warmup_demos, obs_dim, act_dim, flag), self.config.warmup_rows
            if len(demos) < n:
                raise ValueError(
                    f"--{self.method.replace('-', '_')}.warmup_rows {n}: {self.config.warmup_demos} holds "
                    f"only {len(demos)} rows"
                )
            self._warmup_rows = demos.gather(np.arange(n))
        return self._warmup_rows

    def warm_start(self, state, seed):
        rows = self.warmup_rows(state.obs_dim, state.act_dim)
        if rows is not None and self.config.warmup_steps:
            state, _ = hil.warm_up(state, rows["obs"], rows["behavior_action"], self.config.warmup_steps, seed)
        return state

    def initial_buffer(self, obs_dim, act_dim, total_steps):
        """Without warm-up the base's empty buffer; with it, one of ``N + total_steps + 1`` rows
        (at most ``buffer_capacity``, which must hold the ``N`` warm-up rows) that starts with them."""
        rows = self.warmup_rows(obs_dim, act_dim)
        if rows is None:
            return super().initial_buffer(obs_dim, act_dim, total_steps)
        n = len(rows["obs"])
        if self.config.buffer_capacity < n:
            raise ValueError(f"buffer_capacity {self.config.buffer_capacity} cannot hold the {n} warm-up rows")
        buffer = ReplayBuffer(min(self.config.buffer_capacity, n + total_steps + 1), obs_dim, act_dim)
        buffer.add_batch({**rows, "takeover": np.full(n, float(self.demos_as_takeover), np.float32)})
        return buffer


class HGDAggerLearner(_ImitationLearner):
    """HG-DAgger (Kelly et al. 2019): imitate the human's takeover actions only; its warm-up rows
    join the takeover rows (the aggregated data set is the initial human data plus the
    corrections)."""

    method = "hg-dagger"
    demos_as_takeover = True


class IWRLearner(_ImitationLearner):
    """IWR (Mandlekar et al. 2020): imitate every executed action, half of each batch takeovers;
    its warm-up rows join the non-intervention rows, so the interventions keep their half."""

    method = "iwr"
    demos_as_takeover = False


class _OnPolicyLearner(Learner):
    """On-policy learners on HACO's actor (PPO, :mod:`haco_jax.baselines.ppo`; CPO overrides
    :attr:`impl`): one update per rollout of ``rollout_length`` env steps, on exactly its rows
    (:class:`haco_jax.schedule.OnPolicyScheduler`)."""

    needs_human = False
    impl = ppo
    on_policy = True

    @property
    def rollout_length(self) -> int:
        return self.config.rollout_length

    batch_size = learning_starts = rollout_length
    updates_per_step, update_block = 1, 1


class PPORSLearner(_OnPolicyLearner):
    """PPO with reward shaping ``r - cost_penalty * c`` (Schulman et al. 2017)."""

    method = "ppo-rs"
    metric_keys = ("ppo/loss", "ppo/kl", "ppo/entropy", "ppo/clip_fraction", "ppo/kl_coeff", "value/loss", "value/v",
                   "rollout/episode_cost")  # fmt: skip


class PPOLagLearner(_OnPolicyLearner):
    """PPO-Lagrangian (Stooke et al. 2020; Ray et al. 2019)."""

    method = "ppo-lag"
    metric_keys = PPORSLearner.metric_keys + ("cost_value/loss", "lagrange/penalty")


class GAILLearner(Learner):
    """GAIL with a SAC generator on expert demonstrations, no human (:mod:`haco_jax.baselines.gail`).
    The demonstrations are read once from ``config.demos`` and held here as device arrays,
    passed to every update: they stay out of the train state and so out of the checkpoints
    (a resumed run reads them again)."""

    method = "gail"
    needs_human = False
    impl = gail
    metric_keys = ("gail/disc_loss", "gail/grad_penalty", "gail/d_expert", "gail/d_agent", "gail/reward",
                   "sac/q_loss", "sac/q", "policy/loss", "policy/log_prob", "alpha/value")  # fmt: skip

    def __init__(self, config):
        super().__init__(config)
        # host arrays until create() checks the dims
        self.demos = gail.demo_pairs(load_demos(config.demos, flag="--gail.demos"))
        if config.absorbing:  # the absorbing state's D, a column only where it exists
            self.metric_keys = (*type(self).metric_keys, "gail/d_absorbing")

    def create(self, obs_dim, act_dim, seed):
        self.demos = gail.device_demos(self.demos, obs_dim, act_dim, self.config.demos)
        return super().create(obs_dim, act_dim, seed)

    def update(self, state, batch):
        return gail.update(state, batch, self.demos)

    def update_many(self, state, batches):
        return gail.update_many(state, batches, self.demos)


class CPOLearner(_OnPolicyLearner):
    """CPO (Achiam et al. 2017): the on-policy learner with the trust-region step
    (:mod:`haco_jax.baselines.cpo_learner`)."""

    method = "cpo"
    impl = cpo_learner
    metric_keys = ("cpo/kl", "cpo/case", "cpo/accepted", "cpo/step_fraction", "cpo/nu", "cpo/lambda", "cpo/c",
                   "value/loss", "cost_value/loss", "value/v", "rollout/episode_cost",
                   "rollout/episode_length")  # fmt: skip


class PVPLearner(Learner):
    """PVP (Peng et al. 2023), proxy value propagation on TD3 (:mod:`haco_jax.baselines.pvp`): the
    human's takeovers drive it as they drive HACO; its batches carry ``takeover_start``
    (:func:`pvp.gather`) and it acts with TD3's deterministic actor (:func:`pvp.act`)."""

    method = "pvp"
    needs_human = True
    impl = pvp
    metric_keys = ("pvp/td_loss", "pvp/pv_loss", "pvp/q_human", "pvp/q_novice", "pvp/q_behavior", "pvp/target",
                   "policy/loss")  # fmt: skip

    def act(self, state, obs, key, deterministic: bool = False):
        return pvp.act(state, obs, key, deterministic)

    def gather(self, buffer, indices):
        return pvp.gather(buffer, indices)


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
