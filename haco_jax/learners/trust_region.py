"""Trust-region maths over a flax actor's flat parameters (TRPO/CPO): flattening, conjugate
gradients, the diagonal-Gaussian KL and its Fisher-vector product. Pure, jittable functions.

Shapes: ``P`` actor parameters (flattened), ``N`` rollout rows, ``O`` observation dim, ``A``
action dim. The actor is :class:`haco_jax.networks.TanhGaussianActor`: ``apply_fn(params, obs
(N, O)) -> (mean, log_std)``, each ``(N, A)``, of the *pre-tanh* Gaussian. ``tanh`` is a
bijection, so the KL between two tanh-Gaussians equals the KL between their pre-tanh Gaussians,
and the likelihood ratio of an action equals that of its pre-tanh value (the Jacobian cancels).

The Fisher-vector product uses first-order autodiff only (a VJP and its linear transpose, the
JVP): the actor's dense layers have hand-written VJPs (:mod:`haco_jax.layers`), which JAX cannot
differentiate in forward mode, so ``jvp(grad(kl))`` and ``jax.hessian`` do not apply to them.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

Params = Any
ApplyFn = Callable[[Params, jax.Array], tuple[jax.Array, jax.Array]]


def flatten(params: Params) -> tuple[jax.Array, Callable[[jax.Array], Params]]:
    """``params`` -> ``(flat (P,), unravel)``, ``unravel(flat)`` rebuilding the pytree."""
    return ravel_pytree(params)


def flat_policy(apply_fn: ApplyFn, unravel: Callable, obs: jax.Array) -> Callable[[jax.Array], tuple]:
    """``flat (P,) -> (mean, log_std)`` each ``(N, A)``: the actor at ``obs`` as a function of
    its flat parameters."""
    return lambda flat: apply_fn(unravel(flat), obs)


def conjugate_gradient(
    fvp: Callable[[jax.Array], jax.Array], b: jax.Array, iters: int, residual_tol: float = 1e-10
) -> jax.Array:
    """Approximately solve ``H x = b`` for a symmetric positive-definite ``H`` given as ``fvp(v)
    = H v``; ``b (P,)`` -> ``x (P,)``, starting at ``x = 0``.

    At most ``iters`` iterations (a ``lax.while_loop``), stopping early once the squared residual
    ``|b - H x|^2`` is at most ``residual_tol``. Exact after ``P`` iterations in exact arithmetic.
    """

    def cond(carry):
        i, _, _, _, rdotr = carry
        return (i < iters) & (rdotr > residual_tol)

    def body(carry):
        i, x, r, p, rdotr = carry
        hp = fvp(p)
        alpha = rdotr / jnp.vdot(p, hp)
        x = x + alpha * p
        r = r - alpha * hp
        new_rdotr = jnp.vdot(r, r)
        p = r + (new_rdotr / rdotr) * p
        return i + 1, x, r, p, new_rdotr

    b = jnp.asarray(b)
    init = (jnp.zeros((), jnp.int32), jnp.zeros_like(b), b, b, jnp.vdot(b, b))
    return jax.lax.while_loop(cond, body, init)[1]


def gaussian_kl(mean_p: jax.Array, log_std_p: jax.Array, mean_q: jax.Array, log_std_q: jax.Array) -> jax.Array:
    """``KL(N(mean_p, std_p^2) || N(mean_q, std_q^2))`` of diagonal Gaussians, summed over the
    last axis: ``(..., A)`` -> ``(...)`` nats."""
    var_ratio = jnp.exp(2.0 * (log_std_p - log_std_q))
    z = (mean_p - mean_q) * jnp.exp(-log_std_q)
    return jnp.sum(log_std_q - log_std_p + 0.5 * (var_ratio + z * z) - 0.5, axis=-1)


def fisher_vector_product(
    apply_fn: ApplyFn, unravel: Callable, flat: jax.Array, obs: jax.Array, damping: float
) -> Callable[[jax.Array], jax.Array]:
    """``fvp(v (P,)) -> (H + damping I) v (P,)``, ``H`` the Hessian at ``theta = flat`` of the
    mean KL ``mean_s KL(pi_flat(.|s) || pi_theta(.|s))`` over the rows of ``obs (N, O)``.

    At ``theta = flat`` the KL's gradient in the distribution parameters is zero, so its Hessian
    is exactly ``J^T M J``: ``J`` the Jacobian of ``(mean, log_std)`` in ``theta``, ``M`` the KL's
    Hessian in ``(mean, log_std)``, diagonal ``1 / std^2`` (mean) and ``2`` (log-std), over ``N``.
    ``J v`` is the linear transpose of the VJP, so the actor is linearised once for all products.
    """
    (mean, log_std), vjp_fn = jax.vjp(flat_policy(apply_fn, unravel, obs), flat)
    jvp_fn = jax.linear_transpose(vjp_fn, (mean, log_std))
    rows = obs.shape[0]
    mean_weight = jnp.exp(-2.0 * log_std) / rows

    def fvp(v: jax.Array) -> jax.Array:
        ((d_mean, d_log_std),) = jvp_fn((v,))
        (hv,) = vjp_fn((mean_weight * d_mean, (2.0 / rows) * d_log_std))
        return hv + damping * v

    return fvp
