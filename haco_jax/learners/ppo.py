"""PPO-RS and PPO-Lag: on-policy PPO on HACO's tanh-Gaussian actor (paper Table 1 baselines).

PPO (Schulman et al. 2017) with RLlib's loss, as the paper's authors ran it: per minibatch,
``-mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A)) + kl_coeff * mean KL(pi_old || pi) -
entropy_coeff * mean H``, ``rho = exp(log pi(a) - log pi_old(a))``. The log-probabilities of the
executed actions use ``atanh`` of the action clipped to ``±(1 - 1e-6)`` with the tanh log-det
(:func:`haco_jax.networks.tanh_gaussian_log_prob`); the KL and the entropy are the
pre-tanh Gaussians' (closed form; the KL of the tanh-squashed distributions is the same, the
squashing being invertible). ``kl_coeff`` starts at the paper's 0.2 and adapts like RLlib's
(``PPOConfig.kl_target`` 0.01). ``epochs`` (20) passes over the rollout (4000 rows) in
minibatches of 100, all in one jitted ``lax.scan`` whose permutations come from the state's key.

* **PPO-RS** (``--method ppo-rs``): the advantage is GAE of ``r - cost_penalty * c``.
* **PPO-Lag** (``--method ppo-lag``; Stooke et al. 2020, Ray et al. 2019's PPO-Lagrangian): a
  second value network for the cost, cost GAE advantages ``A_c``, the multiplier ``lambda`` from
  the rollout's mean episode cost, and the advantage ``(A_r - lambda A_c) / (1 + lambda)``
  (:func:`lagrangian_advantage`).

**The policy-improvement interface** (the hook for CPO): the shared part of every on-policy
learner (GAE, the episode-cost estimate, the multiplier, the value and cost-value regressions,
:mod:`haco_jax.learners.on_policy`) calls one pure function::

    policy_step(actor: TrainState, rollout: on_policy.Rollout, episode_cost: f32[], config)
        -> (new actor TrainState, metrics: dict[str, f32[]])

``rollout`` holds ``obs (T, O)``, ``actions (T, A)``, ``old_log_prob (T,)``, ``old_mean`` /
``old_log_std (T, A)`` (the acting policy's pre-tanh Gaussian), ``adv_reward (T,)`` (standardized),
``adv_cost (T,)`` (centred), ``returns`` / ``cost_returns (T,)``, ``penalty`` (lambda), ``kl_coeff``,
``episode_length`` (the mean episode length, steps) and a PRNG ``key``; ``episode_cost`` is the
rollout's mean episode cost; ``config`` the learner's config (static). It is traced inside the
update's ``jit``. A metric ``"ppo/kl"`` (mean KL(old || new)) drives the adaptive KL coefficient.
The CPO learner
(:mod:`haco_jax.learners.cpo_learner`) is ``update, update_many = on_policy.make_updates(policy_step)``
with its own step and ``create = on_policy.create``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax.training.train_state import TrainState

from haco_jax.learners import on_policy
from haco_jax.learners.base import Learner, Pure
from haco_jax.learners.on_policy import BATCH_KEYS, Rollout, create
from haco_jax.networks import tanh_gaussian_log_prob

__all__ = ["BATCH_KEYS", "create", "update", "update_many", "policy_step", "ppo_loss"]


def diag_gaussian_kl(mean0, log_std0, mean1, log_std1) -> jax.Array:
    """``KL(N(mean0, e^log_std0) || N(mean1, e^log_std1))`` (...,) of diagonal Gaussians (..., A), nats."""
    var0, var1 = jnp.exp(2.0 * log_std0), jnp.exp(2.0 * log_std1)
    return jnp.sum(log_std1 - log_std0 + (var0 + (mean0 - mean1) ** 2) / (2.0 * var1) - 0.5, axis=-1)


def gaussian_entropy(log_std) -> jax.Array:
    """Entropy (...,) of a diagonal Gaussian with ``log_std`` (..., A), nats."""
    return jnp.sum(log_std + 0.5 * jnp.log(2.0 * jnp.pi * jnp.e), axis=-1)


def clipped_surrogate(log_prob, old_log_prob, advantages, clip: float) -> tuple[jax.Array, jax.Array]:
    """PPO's ``mean(min(rho A, clip(rho, 1 - clip, 1 + clip) A))`` over (B,) rows and the share of
    rows whose ratio is outside the clip range."""
    ratio = jnp.exp(log_prob - old_log_prob)
    surrogate = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages)
    return jnp.mean(surrogate), jnp.mean((jnp.abs(ratio - 1.0) > clip).astype(jnp.float32))


def lagrangian_advantage(adv_reward, adv_cost, penalty) -> jax.Array:
    """PPO-Lag's advantage ``(A_r - lambda A_c) / (1 + lambda)`` (equal to ``A_r`` at lambda 0)."""
    return (adv_reward - penalty * adv_cost) / (1.0 + penalty)


def ppo_loss(params, apply_fn, mb: Rollout, config) -> tuple[jax.Array, dict]:
    """PPO's loss on one minibatch ``mb`` (a :class:`Rollout` of (B, ...) rows); returns (loss, metrics)."""
    mean, log_std = apply_fn(params, mb.obs)
    log_prob = tanh_gaussian_log_prob(mean, log_std, mb.actions)
    adv = lagrangian_advantage(mb.adv_reward, mb.adv_cost, mb.penalty)
    surrogate, clip_frac = clipped_surrogate(log_prob, mb.old_log_prob, adv, config.clip)
    kl = jnp.mean(diag_gaussian_kl(mb.old_mean, mb.old_log_std, mean, log_std))
    entropy = jnp.mean(gaussian_entropy(log_std))
    loss = -surrogate + mb.kl_coeff * kl - config.entropy_coeff * entropy
    return loss, {"ppo/loss": loss, "ppo/kl": kl, "ppo/entropy": entropy, "ppo/clip_fraction": clip_frac}


def policy_step(actor: TrainState, rollout: Rollout, episode_cost, config) -> tuple[TrainState, dict]:
    """PPO's policy improvement (the interface in the module docstring): ``epochs`` passes of Adam
    on :func:`ppo_loss` over minibatches of ``minibatch_size`` rows (permutations from
    ``rollout.key``); metrics are means over the minibatch steps (``episode_cost`` is unused)."""
    del episode_cost
    rows = rollout.obs.shape[0]
    indices = on_policy.minibatch_indices(rollout.key, rows, config.minibatch_size, config.epochs)
    per_row = {k: getattr(rollout, k) for k in on_policy.ROW_FIELDS}

    def sgd(state, idx):
        mb = rollout.replace(**{k: v[idx] for k, v in per_row.items()})
        (_, metrics), grads = jax.value_and_grad(ppo_loss, has_aux=True)(state.params, state.apply_fn, mb, config)
        return state.apply_gradients(grads=grads), metrics

    actor, metrics = jax.lax.scan(sgd, actor, indices)
    return actor, jax.tree_util.tree_map(jnp.mean, metrics)


#: ``update(state, rows)``: one jitted on-policy update on one rollout's rows (``BATCH_KEYS``,
#: ``(T, ...)`` in time order); ``update_many``: ``K`` of them in a ``lax.scan``.
update, update_many = on_policy.make_updates(policy_step)


# ------------------------------------------------------------------- the trainer's learner
class OnPolicyLearner(Learner):
    """On-policy learners on HACO's actor (PPO, :mod:`haco_jax.learners.ppo`; CPO overrides
    :attr:`pure`): one update per rollout of ``rollout_length`` env steps, on exactly its rows
    (:class:`haco_jax.training.schedule.OnPolicyScheduler`)."""

    needs_human = False
    pure = Pure(create, update, update_many, BATCH_KEYS)
    on_policy = True

    @property
    def rollout_length(self) -> int:
        return self.config.rollout_length

    batch_size = learning_starts = rollout_length
    updates_per_step, update_block = 1, 1


class PPORSLearner(OnPolicyLearner):
    """PPO with reward shaping ``r - cost_penalty * c`` (Schulman et al. 2017)."""

    method = "ppo-rs"
    metric_keys = ("ppo/loss", "ppo/kl", "ppo/entropy", "ppo/clip_fraction", "ppo/kl_coeff", "value/loss", "value/v",
                   "rollout/episode_cost")  # fmt: skip


class PPOLagLearner(OnPolicyLearner):
    """PPO-Lagrangian (Stooke et al. 2020; Ray et al. 2019)."""

    method = "ppo-lag"
    metric_keys = PPORSLearner.metric_keys + ("cost_value/loss", "lagrange/penalty")
