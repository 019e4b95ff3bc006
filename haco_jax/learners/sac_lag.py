"""SAC-Lagrangian (SAC-Lag; Ha et al. 2020, "Learning to walk in the real world with minimal
human effort"): SAC on the env reward under a per-episode cost limit, on HACO's networks.

Shapes: ``B`` batch rows, ``A`` action dim, ``M`` = 2 twin members. Per update:

* reward critic (twin, target): :func:`haco_jax.learners.sac.critic_loss` on the plain env
  reward (``cost_penalty`` 0): ``y = r + gamma (1 - d)(min_j Qtarg_j(s', a') - alpha log pi(a'|s'))``;
* cost critic Q_c (twin, its own target), no entropy term (:func:`cost_critic_loss`):
  ``y_c = c + gamma (1 - d) agg_j Qctarg_j(s', a')`` with ``c`` the env cost (1 per new contact
  event / road departure) and ``agg`` = ``config.cost_q_aggregation`` (max: pessimistic);
* actor (:func:`actor_loss`): ``mean(alpha log pi(a|s) - min_i Q_i(s, a) + sg(lambda) agg_i Qc_i(s, a))``;
* temperature: :func:`haco_jax.losses.temperature_loss`;
* multiplier (:func:`multiplier_loss`): ``lambda = softplus(nu) >= 0`` descends
  ``-lambda * sg(mean_s agg_i Qc_i(s, a ~ pi) - d_Q)``, so it grows while the policy's expected
  discounted cost exceeds the threshold ``d_Q`` (:func:`cost_threshold`) and shrinks towards 0
  otherwise; its own Adam (``config.lambda_lr``).

All five losses are evaluated at the parameters the step starts from and differentiated in one
``value_and_grad``. The state keeps the layout of SAC-RS's (``actor``, ``q``, ``temperature``), so
``train_state.act``, evaluation, checkpoints and policy files work unchanged.
"""

from __future__ import annotations

from typing import Mapping

import flax.linen as nn
import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from haco_jax import losses
from haco_jax.config import SACLagConfig
from haco_jax.learners import sac
from haco_jax.learners.base import Learner, Pure
from haco_jax.learners.sac import critic_loss, policy_samples
from haco_jax.train_state import TargetTrainState, apply_all_gradients, jitted_updates, networks, train_state, trainable

BATCH_KEYS = ("obs", "behavior_action", "reward", "env_cost", "next_obs", "terminated")
TRAINABLE = ("actor", "q", "cost_q", "temperature", "multiplier")  # the sub-states one update steps


def cost_threshold(cost_limit: float, gamma: float, horizon: int) -> float:
    """The Q-space threshold ``d_Q = cost_limit * (1 - gamma^T) / ((1 - gamma) T)`` of a
    per-episode cost limit: the discounted cost-to-go of spending the budget evenly, ``cost_limit
    / T`` per step, over a ``T``-step episode (cost units; 0.0667 for limit 1, gamma 0.99, T 1500).
    Chosen over a cost-rate estimate from the batch because it is a constant: the multiplier
    compares a learned Q_c against a fixed target instead of a noisy one."""
    return float(cost_limit * (1.0 - gamma**horizon) / ((1.0 - gamma) * horizon))


def inverse_softplus(x: float) -> float:
    """``nu`` with ``softplus(nu) = x`` (``x > 0``)."""
    return float(x + np.log(-np.expm1(-x)))


class Multiplier(nn.Module):
    """The Lagrange multiplier: holds ``raw_lambda`` (``nu``); ``__call__() -> softplus(nu)``."""

    initial_lambda: float = 1.0

    @nn.compact
    def __call__(self) -> jax.Array:
        raw = self.param("raw_lambda", lambda _: jnp.asarray(inverse_softplus(self.initial_lambda), jnp.float32))
        return jax.nn.softplus(raw)


@struct.dataclass
class SACLagState(sac.SACState):
    """SAC-RS's state (``step``, ``rng``, ``actor``, ``q`` = the twin reward critic,
    ``temperature``) with a twin cost critic ``cost_q``, the Lagrange ``multiplier`` and a
    SAC-Lag config."""

    cost_q: TargetTrainState
    multiplier: TrainState
    config: SACLagConfig = struct.field(pytree_node=False)


def create(config: SACLagConfig, obs_dim: int, act_dim: int, seed: int) -> SACLagState:
    """A fresh SAC-Lag state: random networks, each critic's target equal to it."""
    multiplier = Multiplier(config.initial_lambda)
    multiplier_state = train_state(multiplier, multiplier.init(jax.random.PRNGKey(0)), optax.adam(config.lambda_lr))
    return sac.new_state(SACLagState, config, obs_dim, act_dim, seed, ("cost_q",), multiplier=multiplier_state)


def cost_critic_loss(qc_params, qc_target_params, critic, batch, next_action, gamma: float, aggregation: str):
    """Twin cost-critic TD loss, no entropy term: ``y_c = c + gamma (1 - d) agg_j Qctarg_j(s', a')``,
    ``L = sum_i 0.5 mean((Qc_i(s, a_b) - y_c)^2)``. ``batch``: ``obs``/``next_obs`` (B, O),
    ``behavior_action`` (B, A), ``env_cost``/``terminated`` (B,); ``next_action`` (B, A)
    ``a' ~ pi(.|s')``. Returns ``(loss, metrics)``."""
    not_done = 1.0 - batch["terminated"]
    qc = critic.apply(qc_params, batch["obs"], batch["behavior_action"])  # (M, B)
    qc_next = losses.aggregate_members(critic.apply(qc_target_params, batch["next_obs"], next_action), aggregation)
    target = losses.sg(batch["env_cost"] + gamma * not_done * qc_next)
    loss = losses.td_regression(qc, target)
    return loss, {"cost_q/loss": loss, "cost_q/q": jnp.mean(qc), "cost_q/target": jnp.mean(target)}


def actor_loss(actor_params, q_params, qc_params, actor, critic, obs, noise, alpha, lam, aggregation: str):
    """``L_pi = mean(alpha log pi(a|s) - min_i Q_i(s, a) + lambda agg_i Qc_i(s, a))``, ``a ~ pi(.|s)``
    from ``noise`` (B, A); critics, ``alpha`` and ``lambda`` held constant. Returns ``(loss,
    metrics)``; ``metrics["lagrange/qc_policy"]`` is ``mean_s agg_i Qc_i(s, a)`` (the multiplier's
    input) and ``metrics["policy/log_prob"]`` the temperature loss's."""
    action, log_prob = losses.policy_action(actor, actor_params, obs, noise)
    q = jnp.min(critic.apply(losses.sg(q_params), obs, action), axis=0)  # (B,)
    qc = losses.aggregate_members(critic.apply(losses.sg(qc_params), obs, action), aggregation)  # (B,)
    loss = jnp.mean(alpha * log_prob - q + losses.sg(lam) * qc)
    metrics = {"policy/loss": loss, "policy/log_prob": jnp.mean(log_prob), "policy/q": jnp.mean(q)}
    return loss, {**metrics, "lagrange/qc_policy": jnp.mean(qc)}


def multiplier_loss(multiplier_params, qc_policy: jax.Array, threshold: float):
    """``L_lambda = -softplus(nu) * sg(qc_policy - d_Q)`` (``qc_policy`` the scalar mean policy
    cost value, ``threshold`` = ``d_Q``): gradient descent raises ``lambda`` while the constraint
    is violated. Returns ``(loss, metrics)``."""
    lam = jax.nn.softplus(multiplier_params["params"]["raw_lambda"])
    violation = losses.sg(qc_policy - threshold)
    loss = -lam * violation
    return loss, {"lagrange/loss": loss, "lagrange/lambda": lam, "lagrange/violation": violation}


def _update_step(state: SACLagState, batch: Mapping[str, jax.Array]):
    config = state.config
    actor, critic, _ = networks(config, state.act_dim)
    agg = config.cost_q_aggregation
    threshold = cost_threshold(config.cost_limit, config.gamma, config.horizon)
    rng, noise_now, alpha, next_action, next_log_prob = policy_samples(state, actor, batch)
    lam = jax.nn.softplus(state.multiplier.params["params"]["raw_lambda"])

    def total(p):
        q_loss, metrics = critic_loss(
            p["q"], state.q.target_params, critic, batch, next_action, next_log_prob, alpha, config.gamma, 0.0
        )
        qc_loss, qc_metrics = cost_critic_loss(
            p["cost_q"], state.cost_q.target_params, critic, batch, next_action, config.gamma, agg
        )
        pi_loss, pi_metrics = actor_loss(
            p["actor"], p["q"], p["cost_q"], actor, critic, batch["obs"], noise_now, alpha, lam, agg
        )
        a_loss, a_metrics = losses.temperature_loss(
            p["temperature"], pi_metrics["policy/log_prob"], config.resolved_target_entropy(state.act_dim)
        )
        l_loss, l_metrics = multiplier_loss(p["multiplier"], pi_metrics["lagrange/qc_policy"], threshold)
        metrics = {**metrics, **qc_metrics, **pi_metrics, **a_metrics, **l_metrics}
        return q_loss + qc_loss + pi_loss + a_loss + l_loss, metrics

    (_, metrics), grads = jax.value_and_grad(total, has_aux=True)(trainable(state, TRAINABLE))
    return apply_all_gradients(state, grads, config.tau, rng=rng), metrics


#: ``update(state, batch)``: one jitted step (keys ``BATCH_KEYS``; extras ignored);
#: ``update_many(state, batches)``: ``K`` steps in one ``lax.scan`` (leading ``K`` axis).
update, update_many = jitted_updates(_update_step, BATCH_KEYS)


# ------------------------------------------------------------------- the trainer's learner
class SACLagLearner(Learner):
    """SAC-Lagrangian, the agent driving alone under a cost limit (:mod:`haco_jax.learners.sac_lag`)."""

    method = "sac-lag"
    needs_human = False
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("sac/q_loss", "sac/q", "cost_q/loss", "cost_q/q", "lagrange/lambda", "lagrange/violation",
                   "policy/loss", "policy/log_prob", "alpha/value")  # fmt: skip
