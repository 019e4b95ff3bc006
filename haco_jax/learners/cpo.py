"""CPO's policy step (Achiam, Held, Tamar & Abbeel 2017, "Constrained Policy Optimization"):
the trust-region step of its Sec. 6 with the closed-form dual of its Appendix 10.2, the
infeasible-case recovery step, and a backtracking line search. Pure, jittable functions.

One step per rollout, from the parameters ``theta_k`` that collected it. With ``g`` the
gradient of the reward surrogate ``L(theta) = mean(ratio * A)``, ``b`` the gradient of the cost
surrogate in episode-cost units ``T * mean(ratio * A_c)`` (``T``: ``CPOConfig.cost_horizon``),
``c = J_c - d`` (mean episode cost of the rollout minus the cost limit), ``H`` the Hessian of
the mean KL (the Fisher, :func:`~haco_jax.learners.trust_region.fisher_vector_product`) and
``delta`` the KL bound, the step ``x`` solves

    max_x g.x   s.t.   c + b.x <= 0,   0.5 x' H x <= delta.

With ``v = H^-1 g``, ``w = H^-1 b`` (conjugate gradients), ``q = g.v``, ``r = g.w``, ``s = b.w``,
``A = q - r^2 / s``, ``B = 2 delta - c^2 / s``, the cases (:func:`solve_dual`, ``case`` metric):

* 3, constraint inactive (``c < 0``, ``B < 0``: the whole trust region is feasible): the TRPO
  step, ``lambda = sqrt(q / 2 delta)``, ``nu = 0``.
* 2, feasible, the constraint boundary crosses the trust region (``c < 0``, ``B >= 0``), and
* 1, ``theta_k`` infeasible but the region holds feasible points (``c >= 0``, ``B >= 0``):
  ``lambda`` maximises the dual ``f_a(l) = -(A / l + B l) / 2 + r c / s`` on the interval where
  ``nu = (l c + r) / s > 0``, or ``f_b(l) = -(q / l + 2 delta l) / 2`` (``nu = 0``) on the other
  interval, whichever is larger (each concave: its maximiser ``sqrt(A / B)`` resp. ``sqrt(q / 2
  delta)`` projected onto its interval); ``x = (v - nu w) / lambda``.
* 0, infeasible (``c >= 0``, ``B < 0``): the recovery step ``x = -sqrt(2 delta / s) w``, which
  only decreases the cost (``lambda = 0``, ``nu = sqrt(2 delta / s)`` reported).

These are the paper's formulas written for ascent on ``g`` with the KL bound ``0.5 x' H x <=
delta`` (the appendix states a minimisation with ``x' H x <= delta``). The line search
(:func:`line_search`) tries ``theta_k + ratio^j x`` and keeps the first candidate whose mean KL
is at most ``delta``, whose cost surrogate rises by at most ``max(-c, 0)`` (stays within the
limit; does not rise when infeasible) and, in the feasible cases 2-3, whose reward surrogate
improves; none -> ``theta_k`` is kept.

Ratios: ``pi_theta(a|s) / pi_k(a|s)`` of the rollout action, computed from its pre-tanh value
``atanh(a)`` (``a`` clipped to ``1 - 1e-6`` in magnitude) under the new and the old parameters;
the tanh Jacobian cancels. ``batch["old_log_prob"]`` is only compared with the recomputed old
log-probability (metric ``cpo/old_log_prob_gap``: non-zero if the actor changed since the
rollout or actions saturated). The reward advantages' scale does not matter (the step is
invariant to a positive scaling of ``g``); the cost advantages must be in cost units.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Mapping, Optional

import jax
import jax.numpy as jnp
from flax.training.train_state import TrainState

from haco_jax.config import CPOConfig
from haco_jax.learners import trust_region as tr
from haco_jax.networks import ACTION_CLIP, gaussian_log_prob, tanh_log_det

BATCH_KEYS = ("obs", "actions", "old_log_prob", "advantages", "cost_advantages")
EPS = 1e-8
#: ``case`` metric values (see the module doc).
RECOVERY, INFEASIBLE, ACTIVE, INACTIVE = 0, 1, 2, 3


def solve_dual(q: jax.Array, r: jax.Array, s: jax.Array, c: jax.Array, delta: float) -> tuple:
    """The closed-form CPO dual: scalars ``q = g'H^-1 g``, ``r = g'H^-1 b``, ``s = b'H^-1 b``,
    ``c = J_c - d``, ``delta`` -> ``(lam, nu, case)`` (float, float, int32; cases in the module
    doc). ``x = (v - nu w) / lam`` in cases 1-3; case 0 is the recovery step (``lam = 0``)."""
    s_safe = jnp.maximum(s, EPS)
    a_term = jnp.maximum(q - r * r / s_safe, 0.0)
    b_term = 2.0 * delta - c * c / s_safe
    trpo_lam = jnp.sqrt(q / (2.0 * delta))
    # nu = (lam c + r) / s > 0 on one side of lam = -r / c: [t, inf) if c > 0, [0, t) if c < 0.
    t = jnp.maximum(-r / jnp.where(c == 0.0, 1.0, c), 0.0)
    inf = jnp.inf
    lo_a = jnp.where(c > 0.0, t, 0.0)
    hi_a = jnp.where(c > 0.0, inf, jnp.where(c < 0.0, t, jnp.where(r > 0.0, inf, 0.0)))
    lo_b = jnp.where(c < 0.0, t, 0.0)
    hi_b = jnp.where(c > 0.0, t, jnp.where(c < 0.0, inf, jnp.where(r > 0.0, 0.0, inf)))
    lam_a = jnp.maximum(jnp.clip(jnp.sqrt(a_term / jnp.maximum(b_term, EPS)), lo_a, hi_a), EPS)
    lam_b = jnp.maximum(jnp.clip(trpo_lam, lo_b, hi_b), EPS)
    f_a = -0.5 * (a_term / lam_a + b_term * lam_a) + r * c / s_safe
    f_b = -0.5 * (q / lam_b + 2.0 * delta * lam_b)
    f_a = jnp.where(hi_a > lo_a, f_a, -inf)
    f_b = jnp.where(hi_b > lo_b, f_b, -inf)
    lam_mixed = jnp.where(f_a >= f_b, lam_a, lam_b)
    case = jnp.where(
        c < 0.0, jnp.where(b_term < 0.0, INACTIVE, ACTIVE), jnp.where(b_term < 0.0, RECOVERY, INFEASIBLE)
    ).astype(jnp.int32)
    lam = jnp.where(case == INACTIVE, trpo_lam, jnp.where(case == RECOVERY, 0.0, lam_mixed))
    nu = jnp.where(
        case == INACTIVE,
        0.0,
        jnp.where(case == RECOVERY, jnp.sqrt(2.0 * delta / s_safe), jnp.maximum(lam * c + r, 0.0) / s_safe),
    )
    return lam, nu, case


def cpo_direction(
    fvp: Callable[[jax.Array], jax.Array],
    g: jax.Array,
    b: jax.Array,
    c: jax.Array,
    delta: float,
    cg_iters: int,
    residual_tol: float = 1e-10,
) -> tuple[jax.Array, dict]:
    """The CPO step ``x (P,)`` from the gradients ``g``, ``b`` (P,), ``c`` and ``delta`` (module
    doc), ``H^-1`` by :func:`~haco_jax.learners.trust_region.conjugate_gradient` on ``fvp``.

    Returns ``(x, info)``, ``info`` with ``lam``, ``nu``, ``case``, ``q``, ``r``, ``s`` and the
    linear model's predicted reward improvement ``g.x`` (``expected_improvement``).
    """
    v = tr.conjugate_gradient(fvp, g, cg_iters, residual_tol)
    w = tr.conjugate_gradient(fvp, b, cg_iters, residual_tol)
    q, r, s = jnp.vdot(g, v), jnp.vdot(g, w), jnp.vdot(b, w)
    lam, nu, case = solve_dual(q, r, s, c, delta)
    x = jnp.where(case == RECOVERY, -nu * w, (v - nu * w) / jnp.maximum(lam, EPS))
    info = {"lam": lam, "nu": nu, "case": case, "q": q, "r": r, "s": s, "expected_improvement": jnp.vdot(g, x)}
    return x, info


def line_search(
    evaluate: Callable[[jax.Array], tuple[jax.Array, jax.Array, jax.Array]],
    flat: jax.Array,
    direction: jax.Array,
    fractions: jax.Array,
    delta: float,
    c: jax.Array,
    case: jax.Array,
) -> tuple[jax.Array, dict]:
    """Backtracking over the step fractions ``fractions (J,)`` (decreasing), all evaluated at
    once (``vmap``): ``evaluate(flat (P,)) -> (reward_surrogate, cost_surrogate, mean_kl)``.

    Candidate ``flat + f direction`` is acceptable if its mean KL is ``<= delta``, its cost
    surrogate exceeds ``evaluate(flat)``'s by at most ``max(-c, 0)`` and, when ``case >= 2``
    (``theta_k`` feasible), its reward surrogate is larger. Returns ``(new_flat, info)``: the first
    acceptable candidate, or ``flat`` when none is (``fraction`` 0); ``info`` holds ``fraction``,
    ``accepted``, ``backtracks`` (candidates rejected before it) and the accepted point's
    ``kl``, ``reward_change`` and ``cost_change``.
    """
    reward0, cost0, _ = evaluate(flat)
    candidates = flat[None, :] + fractions[:, None] * direction[None, :]
    reward, cost, kl = jax.vmap(evaluate)(candidates)
    ok = (kl <= delta) & (cost - cost0 <= jnp.maximum(-c, 0.0)) & ((case < ACTIVE) | (reward > reward0))
    accepted = jnp.any(ok)
    first = jnp.argmax(ok)
    pick = lambda value, default: jnp.where(accepted, value[first], default)  # noqa: E731
    info = {
        "fraction": pick(fractions, 0.0),
        "accepted": accepted.astype(jnp.float32),
        "backtracks": jnp.where(accepted, first, fractions.shape[0]).astype(jnp.int32),
        "kl": pick(kl, 0.0),
        "reward_change": pick(reward - reward0, 0.0),
        "cost_change": pick(cost - cost0, 0.0),
    }
    return jnp.where(accepted, candidates[first], flat), info


def surrogate_fn(
    actor_state: TrainState, batch: Mapping[str, jax.Array], horizon: jax.Array, unravel: Callable
) -> tuple[Callable, jax.Array]:
    """``(evaluate, old_log_prob)``: ``evaluate(flat) -> (mean(ratio * A), horizon * mean(ratio
    * A_c), mean KL(pi_k || pi_flat))`` on the rollout ``batch``, ratios against the actor's current
    parameters (``pi_k``); ``old_log_prob (N,)``, their tanh-Gaussian log-probability of the
    clipped actions (for the gap metric)."""
    obs = batch["obs"]
    pre_tanh = jnp.arctanh(jnp.clip(batch["actions"], -ACTION_CLIP, ACTION_CLIP))
    mean_k, log_std_k = jax.lax.stop_gradient(actor_state.apply_fn(actor_state.params, obs))
    log_prob_k = gaussian_log_prob(pre_tanh, mean_k, log_std_k)
    policy = tr.flat_policy(actor_state.apply_fn, unravel, obs)

    def evaluate(flat):
        mean, log_std = policy(flat)
        ratio = jnp.exp(gaussian_log_prob(pre_tanh, mean, log_std) - log_prob_k)
        reward = jnp.mean(ratio * batch["advantages"])
        cost = horizon * jnp.mean(ratio * batch["cost_advantages"])
        return reward, cost, jnp.mean(tr.gaussian_kl(mean_k, log_std_k, mean, log_std))

    return evaluate, log_prob_k - tanh_log_det(pre_tanh)


@functools.partial(jax.jit, static_argnames=("config",))
def cpo_policy_step(
    actor_state: TrainState,
    batch: Mapping[str, jax.Array],
    episode_cost: jax.Array,
    config: CPOConfig,
    horizon: Optional[jax.Array] = None,
) -> tuple[TrainState, dict[str, jax.Array]]:
    """One CPO policy step on a rollout (jitted; ``config`` static).

    ``batch``: ``obs (N, O)``, ``actions (N, A)`` (executed, in ``(-1, 1)``), ``old_log_prob
    (N,)``, ``advantages (N,)`` (reward), ``cost_advantages (N,)`` (per-step cost units);
    ``episode_cost``: the rollout's mean episode cost ``J_c`` (scalar); ``horizon``: the scale of
    the cost surrogate to episode units (default ``config.resolved_cost_horizon()``; e.g. the mean
    episode length for undiscounted ``J_c``). Returns the actor state with the accepted parameters
    (``step`` + 1; its optimizer state untouched) and float32 metrics ``cpo/*`` (module doc):
    ``kl``, ``step_fraction``, ``accepted``, ``backtracks``, ``case``, ``surrogate_improvement``
    (reward surrogate change), ``cost_surrogate_change`` (episode units), ``expected_improvement``,
    ``nu``, ``lambda``, ``c``, ``q``, ``r``, ``s``, ``old_log_prob_gap``.
    """
    horizon = config.resolved_cost_horizon() if horizon is None else horizon
    flat, unravel = tr.flatten(actor_state.params)
    evaluate, old_log_prob = surrogate_fn(actor_state, batch, horizon, unravel)
    g, b = jax.jacrev(lambda f: evaluate(f)[:2])(flat)
    c = jnp.asarray(episode_cost, jnp.float32) - config.cost_limit
    fvp = tr.fisher_vector_product(actor_state.apply_fn, unravel, flat, batch["obs"], config.cg_damping)
    direction, info = cpo_direction(fvp, g, b, c, config.target_kl, config.cg_iters, config.cg_residual_tol)
    fractions = config.backtrack_ratio ** jnp.arange(config.backtrack_steps, dtype=jnp.float32)
    new_flat, search = line_search(evaluate, flat, direction, fractions, config.target_kl, c, info["case"])
    metrics: dict[str, Any] = {
        "cpo/kl": search["kl"],
        "cpo/step_fraction": search["fraction"],
        "cpo/accepted": search["accepted"],
        "cpo/backtracks": search["backtracks"],
        "cpo/case": info["case"],
        "cpo/surrogate_improvement": search["reward_change"],
        "cpo/cost_surrogate_change": search["cost_change"],
        "cpo/expected_improvement": info["expected_improvement"],
        "cpo/nu": info["nu"],
        "cpo/lambda": info["lam"],
        "cpo/c": c,
        "cpo/q": info["q"],
        "cpo/r": info["r"],
        "cpo/s": info["s"],
        "cpo/old_log_prob_gap": jnp.mean(jnp.abs(batch["old_log_prob"] - old_log_prob)),
    }
    metrics = {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}
    return actor_state.replace(step=actor_state.step + 1, params=unravel(new_flat)), metrics
