"""CPO as a learner of the one trainer (``--method cpo``): the on-policy learner with CPO's step.

The shared on-policy update (:mod:`haco_jax.learners.on_policy`: GAE of the reward and of the
cost, the rollout's mean episode cost ``J_c`` and mean episode length, the reward and cost value
regressions; one update per rollout, :class:`haco_jax.training.schedule.OnPolicyScheduler`) with
:func:`policy_step` as its policy improvement: an adapter from the :class:`~haco_jax.learners.
on_policy.Rollout` to the trust-region step :func:`haco_jax.learners.cpo.cpo_policy_step`.

* The cost value network is always on (``CPOConfig.cost_critic``); there is no Lagrange
  multiplier (``lagrangian`` False: the on-policy ``penalty`` stays 0), the constraint lives in
  the step. No reward shaping (``cost_penalty`` 0).
* Reward advantages are standardized over the rollout (the step is invariant to their positive
  scale); cost advantages are centred only, so they stay in per-step cost units
  (``normalize_advantages``).
* ``horizon``, the factor from the per-step cost surrogate ``mean(ratio * A_c)`` to episode cost
  units, is the rollout's mean episode length (``Rollout.episode_length``; safety-starter-agents'
  ``c = (J_c - d) / episode length`` against the per-step surrogate, the same constraint scaled
  by the length), unless ``CPOConfig.cost_horizon`` fixes it.
* The actor's Adam state is carried but never steps (``CPOConfig.lr`` 0): the line search sets
  the parameters.
"""

from __future__ import annotations

import jax
from flax.training.train_state import TrainState

from haco_jax.learners import cpo, on_policy
from haco_jax.learners.base import Pure
from haco_jax.learners.on_policy import BATCH_KEYS, Rollout, create
from haco_jax.learners.ppo import OnPolicyLearner

__all__ = ["BATCH_KEYS", "create", "update", "update_many", "policy_step", "step_batch", "step_horizon"]


def step_batch(rollout: Rollout) -> dict[str, jax.Array]:
    """The batch of :func:`~haco_jax.learners.cpo.cpo_policy_step` from a rollout of ``T`` rows:
    ``obs (T, O)``, ``actions (T, A)``, ``old_log_prob (T,)``, ``advantages (T,)`` (reward, as the
    rollout holds them) and ``cost_advantages (T,)`` (per-step cost units, not standardized)."""
    return {
        "obs": rollout.obs,
        "actions": rollout.actions,
        "old_log_prob": rollout.old_log_prob,
        "advantages": rollout.adv_reward,
        "cost_advantages": rollout.adv_cost,
    }


def step_horizon(rollout: Rollout, config) -> jax.Array:
    """The cost surrogate's horizon (env steps, scalar): ``config.cost_horizon`` when set, else the
    rollout's mean episode length."""
    return rollout.episode_length if config.cost_horizon is None else config.cost_horizon


def policy_step(actor: TrainState, rollout: Rollout, episode_cost, config) -> tuple[TrainState, dict]:
    """CPO's policy improvement (:mod:`haco_jax.learners.ppo`'s interface): one trust-region step
    on the whole rollout against ``c = episode_cost - cost_limit``; metrics ``cpo/*``."""
    return cpo.cpo_policy_step(actor, step_batch(rollout), episode_cost, config, horizon=step_horizon(rollout, config))


#: ``update(state, rows)``: one jitted on-policy CPO update on one rollout's rows (``BATCH_KEYS``,
#: ``(T, ...)`` in time order); ``update_many``: ``K`` of them in a ``lax.scan``.
update, update_many = on_policy.make_updates(policy_step)


# ------------------------------------------------------------------- the trainer's learner
class CPOLearner(OnPolicyLearner):
    """CPO (Achiam et al. 2017): the on-policy learner with the trust-region step
    (:mod:`haco_jax.learners.cpo_learner`)."""

    method = "cpo"
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("cpo/kl", "cpo/case", "cpo/accepted", "cpo/step_fraction", "cpo/nu", "cpo/lambda", "cpo/c",
                   "value/loss", "cost_value/loss", "value/v", "rollout/episode_cost",
                   "rollout/episode_length")  # fmt: skip
