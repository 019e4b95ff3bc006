"""HACO objectives as pure functions (docs/design.md §3).

Every loss takes parameters, a batch and pre-drawn noise/samples, and returns ``(loss, metrics)``
(``metrics``: scalar diagnostics). Nothing here reads the env reward or cost: HACO is reward-free.

Batch fields used (``B`` rows, ``O`` obs dim, ``A`` action dim):
    obs (B, O), agent_action a_n (B, A), behavior_action a_b (B, A) (= a_h when takeover),
    takeover I (B,) in {0, 1}, intervention_cost C (B,), next_obs (B, O), terminated d (B,).

Notation follows docs/design.md §3; ``sg`` is ``jax.lax.stop_gradient``; the twin critics are a
:class:`~haco_jax.networks.CriticEnsemble` (member axis first). :func:`bc_row_losses`: BC's row loss.
The update differentiates all four in one pass, :func:`haco_jax.learners.haco.haco_objective`
(equal in value and gradient to their sum, tested against float64 references of each).

``td_loss`` / ``huber_delta`` (``HACOConfig``, static) pick both critics' TD regression penalty:
``"mse"`` (default) ``0.5 * e^2`` or ``"huber"`` (:func:`td_regression`).
"""

from __future__ import annotations

from typing import Any, Mapping

import jax
import jax.numpy as jnp
import optax

from haco_jax.config.common import AGGREGATIONS, CONSERVATIVE_ACTIONS, TD_LOSSES
from haco_jax.networks import (
    ACTION_CLIP,
    CriticEnsemble,
    TanhGaussianActor,
    sample_tanh_gaussian,
    tanh_gaussian_log_prob,
)

Params = Any
Batch = Mapping[str, jax.Array]

sg = jax.lax.stop_gradient


def aggregate_members(q: jax.Array, how: str) -> jax.Array:
    """Combine the critic ensemble over its member axis 0: ``"min"`` or ``"max"``."""
    if how == "min":
        return jnp.min(q, axis=0)
    if how == "max":
        return jnp.max(q, axis=0)
    raise ValueError(f"unknown aggregation {how!r}; expected one of {AGGREGATIONS}")


def td_regression(pred: jax.Array, target: jax.Array, td_loss: str = "mse", huber_delta: float = 1.0) -> jax.Array:
    """TD regression loss of a critic ensemble, summed over members and averaged over rows.

    ``pred`` (M, B) member predictions, ``target`` (B,) (already stop-gradient) ->
    ``sum_i mean_b rho(pred[i, b] - target[b])`` with ``rho(e) = 0.5 * e^2`` (``"mse"``) or
    the Huber penalty ``0.5 * e^2`` if ``|e| <= delta`` else ``delta * (|e| - 0.5 * delta)``
    (``"huber"``, :func:`optax.huber_loss`; equal to ``"mse"`` where every ``|e| <= delta``).
    """
    if td_loss == "mse":
        return jnp.sum(0.5 * jnp.mean((pred - target) ** 2, axis=-1))
    if td_loss == "huber":
        return jnp.sum(jnp.mean(optax.huber_loss(pred, target, delta=huber_delta), axis=-1))
    raise ValueError(f"unknown td_loss {td_loss!r}; expected one of {TD_LOSSES}")


def policy_action(
    actor: TanhGaussianActor, actor_params: Params, obs: jax.Array, noise: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised ``a = tanh(mu + sigma * noise)`` and ``log pi(a|s)``.

    obs (B, O), noise (B, A) standard normal -> action (B, A), log_prob (B,).
    """
    mean, log_std = actor.apply(actor_params, obs)
    return sample_tanh_gaussian(mean, log_std, noise)


def bc_row_losses(params: Params, actor: TanhGaussianActor, obs: jax.Array, action: jax.Array, loss: str):
    """Behaviour cloning per row: losses ``(B,)`` and squared errors of the mode ``(B,)``; the loss
    is ``-log pi(a|s)`` (``"mle"``, ``a`` clipped to ``±ACTION_CLIP``, with the tanh log-det) or the
    squared error of ``tanh(mu)`` (``"mse"``). obs (B, O), action (B, A)."""
    mean, log_std = actor.apply(params, obs)
    sq_err = jnp.sum((jnp.tanh(mean) - jnp.clip(action, -ACTION_CLIP, ACTION_CLIP)) ** 2, axis=-1)
    return (sq_err if loss == "mse" else -tanh_gaussian_log_prob(mean, log_std, action)), sq_err


def pushed_down_q(q_agent: jax.Array, q_extra, how: str) -> jax.Array:
    """The proxy Q the conservative term pushes down, ``(M, B)`` (``HACOConfig.conservative_action``).

    ``q_agent`` (M, B) is ``Q_i(s, a_n)``; ``q_extra`` (M, C, B) the proxy Q at the extra pushed
    actions (``None`` for ``"agent"``): ``"agent"`` -> ``Q_i(s, a_n)`` (the paper's); ``"policy"`` ->
    ``Q_i(s, sg(a~pi))`` (``C = 1``); ``"both"`` -> their mean; ``"logsumexp"`` -> the soft maximum
    ``log sum_j exp Q_i(s, a_j) - log(C + 1)`` over ``a_n`` and the ``C`` candidates
    (:func:`conservative_candidates`), whose gradient pushes down the highest-scored one most."""
    if how == "agent":
        return q_agent
    if how == "policy":
        return q_extra[:, 0]
    if how == "both":
        return 0.5 * (q_agent + q_extra[:, 0])
    if how == "logsumexp":
        stacked = jnp.concatenate([q_agent[:, None], q_extra], axis=1)  # (M, C + 1, B)
        return jax.nn.logsumexp(stacked, axis=1) - jnp.log(float(stacked.shape[1]))
    raise ValueError(f"conservative action {how!r}: expected one of {CONSERVATIVE_ACTIONS}")


def pushed_down_actions(how: str, policy_action=None, candidates=None) -> list:
    """The actions besides ``a_n`` whose proxy Q the conservative term pushes down, stop-gradient
    (``HACOConfig.conservative_action``): ``[sg(policy_action)]`` (B, A) for ``"policy"`` /
    ``"both"``, the ``C`` rows of ``candidates`` (C, B, A) for ``"logsumexp"``, none otherwise.
    The critic scores them after ``[a_b, a_n]``; :func:`pushed_down_q` combines the scores."""
    if how in ("policy", "both"):
        return [sg(policy_action)]
    if how == "logsumexp":
        return list(sg(candidates))
    return []


def conservative_candidates(
    actor: TanhGaussianActor, actor_params: Params, obs: jax.Array, uniform: jax.Array, noise: jax.Array
) -> jax.Array:
    """The stop-gradient candidate actions of the ``"logsumexp"`` push-down, ``(2N, B, A)``: the
    ``N`` uniform draws ``uniform`` (N, B, A) in [-1, 1], then ``N`` samples ``a ~ pi(.|s)`` of
    the current policy from standard-normal ``noise`` (N, B, A); ``obs`` (B, O)."""
    mean, log_std = actor.apply(actor_params, obs)
    sampled = jax.vmap(lambda n: sample_tanh_gaussian(mean, log_std, n)[0])(noise)
    return sg(jnp.concatenate([uniform, sampled.astype(uniform.dtype)], axis=0))


def proxy_terms(
    q_behavior, q_agent, q_next, batch, next_log_prob, alpha, gamma, cql_weight, td_loss="mse", huber_delta=1.0
):
    """Proxy-Q loss from critic outputs: ``q_behavior`` (M, B) = Q_i(s, a_b), ``q_agent`` (M, B)
    the pushed-down Q (:func:`pushed_down_q`; the paper: Q_i(s, a_n)), ``q_next`` (B,) =
    min_j Qtarg_j(s', a'). Returns ``(loss, metrics)``."""
    not_done = 1.0 - batch["terminated"].astype(jnp.float32)
    takeover = batch["takeover"].astype(jnp.float32)
    target = sg(gamma * not_done * (q_next - alpha * next_log_prob))  # (B,), no reward
    td = td_regression(q_behavior, target, td_loss, huber_delta)
    cql_loss = cql_weight * jnp.sum(jnp.mean(takeover * (q_agent - q_behavior), axis=-1))
    n_takeover = jnp.maximum(jnp.sum(takeover), 1.0)
    metrics = {
        "proxy_q/td_loss": td,
        "proxy_q/cql_loss": cql_loss,
        "proxy_q/q_behavior": jnp.mean(q_behavior),
        "proxy_q/target": jnp.mean(target),
        "proxy_q/human_minus_agent": jnp.mean(jnp.sum(takeover * (q_behavior - q_agent), axis=-1) / n_takeover),
    }
    if td_loss != "mse":
        metrics["proxy_q/td_mse"] = td_regression(q_behavior, target)
    return td + cql_loss, metrics


def intervention_terms(qc_agent, qc_next, batch, gamma, td_loss="mse", huber_delta=1.0):
    """Intervention-Q loss from critic outputs: ``qc_agent`` (M, B) = Qc_i(s, a_n),
    ``qc_next`` (B,) = agg_j Qctarg_j(s', a'). Returns ``(loss, metrics)``."""
    not_done = 1.0 - batch["terminated"].astype(jnp.float32)
    target = sg(batch["intervention_cost"].astype(jnp.float32) + gamma * not_done * qc_next)
    loss = td_regression(qc_agent, target, td_loss, huber_delta)
    metrics = {"int_q/loss": loss, "int_q/q_agent": jnp.mean(qc_agent), "int_q/target": jnp.mean(target)}
    if td_loss != "mse":
        metrics["int_q/mse"] = td_regression(qc_agent, target)
    return loss, metrics


def proxy_q_loss(
    q_params: Params,
    q_target_params: Params,
    critic: CriticEnsemble,
    batch: Batch,
    next_action: jax.Array,
    next_log_prob: jax.Array,
    alpha: jax.Array,
    gamma: float,
    cql_weight: float,
    td_loss: str = "mse",
    huber_delta: float = 1.0,
    policy_action_sample: jax.Array | None = None,
    conservative_action: str = "agent",
    candidate_actions: jax.Array | None = None,
) -> tuple[jax.Array, dict]:
    """Twin proxy-Q loss: reward-free soft TD backup + conservative takeover ranking.

    ``y = gamma * (1 - d) * (min_j Qtarg_j(s', a') - alpha * log pi(a'|s'))`` (no reward),
    ``L = sum_i [0.5 * mean((Q_i(s, a_b) - y)^2) + w * mean(I * (Q_i(s, a_n) - Q_i(s, a_b)))]``
    (with ``td_loss="huber"`` the squared TD term is the Huber penalty, :func:`td_regression`;
    the conservative term is the same either way). With ``conservative_action`` ``"policy"`` /
    ``"both"``, ``Q_i(s, a_n)`` there is :func:`pushed_down_q` of it and of
    ``Q_i(s, sg(policy_action_sample))``.

    Args:
        next_action: ``a' ~ pi(.|s')`` (B, A); next_log_prob: ``log pi(a'|s')`` (B,).
        alpha: entropy temperature (scalar; treated as a constant).
        policy_action_sample: ``a ~ pi(.|s)`` (B, A), needed for ``conservative_action`` ``"policy"``
            / ``"both"``; candidate_actions: (C, B, A) (:func:`conservative_candidates`), needed
            for ``"logsumexp"``.
    """
    slots = [batch["behavior_action"], batch["agent_action"]]
    slots += pushed_down_actions(conservative_action, policy_action_sample, candidate_actions)
    q = critic.apply(q_params, batch["obs"], jnp.stack(slots))  # (M, 2 + C, B)
    q_next = jnp.min(critic.apply(q_target_params, batch["next_obs"], next_action), axis=0)
    pushed = pushed_down_q(q[:, 1], q[:, 2:] if len(slots) > 2 else None, conservative_action)
    return proxy_terms(q[:, 0], pushed, q_next, batch, next_log_prob, alpha, gamma, cql_weight, td_loss, huber_delta)


def intervention_q_loss(
    qc_params: Params,
    qc_target_params: Params,
    critic: CriticEnsemble,
    batch: Batch,
    next_action: jax.Array,
    gamma: float,
    aggregation: str,
    td_loss: str = "mse",
    huber_delta: float = 1.0,
) -> tuple[jax.Array, dict]:
    """Twin intervention-Q loss at the **agent** action (official).

    ``y_c = C + gamma * (1 - d) * agg_j Qctarg_j(s', a')``,
    ``L_C = sum_i 0.5 * mean((Qc_i(s, a_n) - y_c)^2)`` (the Huber penalty with
    ``td_loss="huber"``, :func:`td_regression`).
    """
    qc = critic.apply(qc_params, batch["obs"], batch["agent_action"])  # (M, B)
    qc_next = aggregate_members(critic.apply(qc_target_params, batch["next_obs"], next_action), aggregation)
    return intervention_terms(qc, qc_next, batch, gamma, td_loss, huber_delta)


def policy_loss(
    actor_params: Params,
    q_params: Params,
    qc_params: Params | None,
    actor: TanhGaussianActor,
    critic: CriticEnsemble,
    obs: jax.Array,
    noise: jax.Array,
    alpha: jax.Array,
    aggregation: str,
) -> tuple[jax.Array, dict]:
    """``L_pi = mean(alpha * log pi(a|s) - min_i Q_i(s, a) + agg_i Qc_i(s, a))``, a ~ pi(.|s).

    Critic parameters are held constant (stop-gradient): only the actor gets a gradient.
    ``qc_params=None`` drops the intervention term (ablation: no Q_int).
    ``metrics["policy/log_prob"]`` is the mean ``log pi(a|s)`` used by the temperature loss.
    """
    action, log_prob = policy_action(actor, actor_params, obs, noise)
    q = jnp.min(critic.apply(sg(q_params), obs, action), axis=0)  # (B,)
    objective = alpha * log_prob - q
    metrics = {"policy/log_prob": jnp.mean(log_prob), "policy/q": jnp.mean(q)}
    if qc_params is not None:
        qc = aggregate_members(critic.apply(sg(qc_params), obs, action), aggregation)
        objective = objective + qc
        metrics["policy/q_int"] = jnp.mean(qc)
    loss = jnp.mean(objective)
    metrics["policy/loss"] = loss
    return loss, metrics


def temperature_loss(temperature_params: Params, log_prob: jax.Array, target_entropy: float) -> tuple[jax.Array, dict]:
    """``L_alpha = -mean(log_alpha * sg(log pi(a|s) + target_entropy))``.

    ``log_prob`` may be per-row (B,) or its mean (a scalar): the loss is linear in it.
    """
    log_alpha = temperature_params["params"]["log_alpha"]
    loss = -jnp.mean(log_alpha * sg(log_prob + target_entropy))
    return loss, {"alpha/loss": loss, "alpha/value": jnp.exp(log_alpha)}
