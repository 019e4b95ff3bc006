"""Conservative Q-learning, CQL(H) on SAC (Kumar et al. 2020), offline on demonstrations.

Shapes: ``B`` batch rows, ``A`` action dim, ``N`` sampled actions per proposal, ``M`` = 2 twin
members. The reward is the env's, as stored in the demo buffer (the paper's CQL row trains on
the reward of the demos); the env cost is **not** folded in (and is 0 on every row of the
expert demos). Per update (:func:`critic_loss`, the actor's in :func:`actor_loss`):

* TD: ``y = r + gamma (1 - d)(min_j Qtarg_j(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(.|s')``;
* conservative term, per member ``i`` (:func:`conservative_term`):
  ``w * mean_s [beta * log( 1/(3N) sum_k exp(Q_i(s, a_k) / beta - log mu(a_k)) ) - Q_i(s, a_data)]``
  where the ``3N`` actions are ``N`` uniform on ``[-1, 1]^A`` (``log mu = -A log 2``), ``N`` from
  ``pi(.|s)`` and ``N`` from ``pi(.|s')`` (``log mu = log pi``, stop-gradient): an importance
  sampled estimate of the soft maximum ``beta log int exp(Q(s, a) / beta) da`` (``beta`` =
  ``cql_temperature`` 5, ``w`` = ``min_q_weight`` 0.2). The ``-log(3N)`` keeps it an estimate of
  the integral (the authors' code drops the constant; gradients are the same);
* actor: the first ``bc_iterations`` steps ``mean(alpha log pi(a|s) - log pi(a_data|s))`` (max
  likelihood of the demo actions, entropy bonus kept), then SAC's ``mean(alpha log pi(a|s) -
  min_i Q_i(s, a))``; temperature: :func:`haco_jax.losses.temperature_loss` throughout.

The state has SAC-RS's layout, so acting, evaluation, checkpoints and policy files work
unchanged. The trainer runs it offline (:mod:`haco_jax.training.offline`).
"""

from __future__ import annotations

from typing import Mapping

import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np

from haco_jax import losses
from haco_jax.config import CQLConfig
from haco_jax.learners import sac
from haco_jax.learners.base import OfflineLearner, Pure
from haco_jax.losses import bc_row_losses
from haco_jax.networks import sample_tanh_gaussian
from haco_jax.train_state import apply_all_gradients, jitted_updates, networks, trainable

BATCH_KEYS = ("obs", "behavior_action", "reward", "next_obs", "terminated")


@struct.dataclass
class CQLState(sac.SACState):
    """SAC-RS's state (``step``, ``rng``, ``actor``, ``q``, ``temperature``) with a CQL config."""

    config: CQLConfig = struct.field(pytree_node=False)


@struct.dataclass
class CQLSamples:
    """The pre-drawn randomness of one update: ``next_noise`` (B, A) for the TD target's
    ``a' ~ pi(.|s')``, ``noise`` (B, A) for the actor's ``a ~ pi(.|s)``, ``uniform_actions``
    (N, B, A) in ``[-1, 1]``, ``noise_obs`` / ``noise_next_obs`` (N, B, A) standard normal for
    the conservative term's policy actions at ``s`` / ``s'``."""

    next_noise: jax.Array
    noise: jax.Array
    uniform_actions: jax.Array
    noise_obs: jax.Array
    noise_next_obs: jax.Array

    @classmethod
    def draw(cls, key: jax.Array, n: int, batch_size: int, act_dim: int) -> "CQLSamples":
        k = jax.random.split(key, 5)
        return cls(
            next_noise=jax.random.normal(k[0], (batch_size, act_dim)),
            noise=jax.random.normal(k[1], (batch_size, act_dim)),
            uniform_actions=jax.random.uniform(k[2], (n, batch_size, act_dim), minval=-1.0, maxval=1.0),
            noise_obs=jax.random.normal(k[3], (n, batch_size, act_dim)),
            noise_next_obs=jax.random.normal(k[4], (n, batch_size, act_dim)),
        )


def create(config: CQLConfig, obs_dim: int, act_dim: int, seed: int) -> CQLState:
    """A fresh CQL state: random networks, the critic's target equal to it."""
    return sac.new_state(CQLState, config, obs_dim, act_dim, seed)


def conservative_term(q_data, q_sampled, log_density, beta: float, min_q_weight: float):
    """``w * sum_i mean_b [beta * log mean_k exp(q_sampled[i, k, b] / beta - log_density[k, b])
    - q_data[i, b]]`` from ``q_data`` (M, B) = Q_i(s, a_data), ``q_sampled`` (M, K, B) = Q_i at
    the ``K`` sampled actions and their proposal log-densities ``log_density`` (K, B). Returns
    ``(loss, soft maximum (M, B))``."""
    k = q_sampled.shape[1]
    soft_max = beta * (jax.nn.logsumexp(q_sampled / beta - log_density[None], axis=1) - jnp.log(k))
    return min_q_weight * jnp.sum(jnp.mean(soft_max - q_data, axis=-1)), soft_max


def sampled_policy_actions(actor, actor_params, obs: jax.Array, noise: jax.Array):
    """``N`` actions of the policy per state: ``obs`` (B, O), standard normal ``noise`` (N, B, A)
    -> actions (N, B, A) and their log-probabilities (N, B). The actor runs once on the ``B``
    states (its mean and log-std do not depend on the sample), not on ``N`` tiled copies."""
    mean, log_std = actor.apply(actor_params, obs)
    return sample_tanh_gaussian(mean[None], log_std[None], noise)


def critic_loss(q_params, q_target_params, actor_params, actor, critic, batch, samples: CQLSamples, alpha, config):
    """CQL(H) twin-critic loss (module docstring): soft TD + conservative term. ``batch``: ``obs``
    / ``next_obs`` (B, O), ``behavior_action`` (B, A) (the demo action), ``reward`` /
    ``terminated`` (B,). The policy's actions are constants here. Returns ``(loss, metrics)``."""
    obs, next_obs = batch["obs"], batch["next_obs"]
    n, rows, act_dim = samples.uniform_actions.shape
    next_action, next_log_prob = losses.policy_action(actor, actor_params, next_obs, samples.next_noise)
    q_next = jnp.min(critic.apply(q_target_params, next_obs, next_action), axis=0)
    not_done = 1.0 - batch["terminated"]
    target = losses.sg(batch["reward"] + config.gamma * not_done * (q_next - alpha * next_log_prob))
    a_obs, lp_obs = sampled_policy_actions(actor, actor_params, obs, samples.noise_obs)
    a_next, lp_next = sampled_policy_actions(actor, actor_params, next_obs, samples.noise_next_obs)
    sampled = losses.sg(jnp.concatenate([samples.uniform_actions, a_obs, a_next]))
    log_density = losses.sg(jnp.concatenate([jnp.full((n, rows), -act_dim * np.log(2.0)), lp_obs, lp_next]))
    q = critic.apply(q_params, obs, jnp.concatenate([batch["behavior_action"][None], sampled]))  # (M, 1 + 3N, B)
    td = losses.td_regression(q[:, 0], target)
    conservative, soft_max = conservative_term(q[:, 0], q[:, 1:], log_density, config.cql_temperature,
                                               config.min_q_weight)  # fmt: skip
    metrics = {"cql/td_loss": td, "cql/conservative": conservative, "cql/q_data": jnp.mean(q[:, 0]),
               "cql/soft_max": jnp.mean(soft_max), "cql/target": jnp.mean(target)}  # fmt: skip
    return td + conservative, metrics


def actor_loss(actor_params, q_params, actor, critic, batch, noise, alpha, bc_phase):
    """``mean(alpha log pi(a|s) - log pi(a_data|s))`` while ``bc_phase`` (a bool scalar), else
    ``mean(alpha log pi(a|s) - min_i Q_i(s, a))``; ``a ~ pi(.|s)`` from ``noise`` (B, A), critic
    held constant. Returns ``(loss, metrics)``."""
    obs = batch["obs"]
    action, log_prob = losses.policy_action(actor, actor_params, obs, noise)
    q = jnp.min(critic.apply(losses.sg(q_params), obs, action), axis=0)
    nll, _ = bc_row_losses(actor_params, actor, obs, batch["behavior_action"], "mle")
    loss = jnp.mean(alpha * log_prob + jnp.where(bc_phase, nll, -q))
    return loss, {"policy/loss": loss, "policy/log_prob": jnp.mean(log_prob), "policy/data_nll": jnp.mean(nll)}


def _update_step(state: CQLState, batch: Mapping[str, jax.Array]):
    config = state.config
    actor, critic, _ = networks(config, state.act_dim)
    rng, key = jax.random.split(state.rng)
    samples = CQLSamples.draw(key, config.num_sampled_actions, batch["obs"].shape[0], state.act_dim)
    alpha = jnp.exp(state.temperature.params["params"]["log_alpha"])
    bc_phase = state.step < config.bc_iterations

    def total(p):
        q_loss, metrics = critic_loss(p["q"], state.q.target_params, state.actor.params, actor, critic, batch,
                                      samples, alpha, config)  # fmt: skip
        pi_loss, pi_metrics = actor_loss(p["actor"], p["q"], actor, critic, batch, samples.noise, alpha, bc_phase)
        a_loss, a_metrics = losses.temperature_loss(
            p["temperature"], pi_metrics["policy/log_prob"], config.resolved_target_entropy(state.act_dim)
        )
        return q_loss + pi_loss + a_loss, {**metrics, **pi_metrics, **a_metrics}

    (_, metrics), grads = jax.value_and_grad(total, has_aux=True)(trainable(state, sac.TRAINABLE))
    metrics["cql/bc_phase"] = bc_phase.astype(jnp.float32)
    return apply_all_gradients(state, grads, config.tau, rng=rng), metrics


#: ``update(state, batch)``: one jitted step (keys ``BATCH_KEYS``; extras ignored);
#: ``update_many(state, batches)``: ``K`` steps in one ``lax.scan`` (leading ``K`` axis).
update, update_many = jitted_updates(_update_step, BATCH_KEYS)


# ------------------------------------------------------------------- the trainer's learner
class CQLLearner(OfflineLearner):
    """CQL(H), offline on the demo buffer ``config.demos`` (:mod:`haco_jax.learners.cql`)."""

    method = "cql"
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("cql/td_loss", "cql/conservative", "cql/q_data", "cql/soft_max", "cql/bc_phase", "policy/loss",
                   "policy/log_prob", "policy/data_nll", "alpha/value")  # fmt: skip
