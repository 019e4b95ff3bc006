"""Flax modules for HACO: MLP, tanh-Gaussian actor, twin critic ensemble, temperature.

Shapes: ``B`` batch rows, ``O`` observation dim, ``A`` action dim, ``K`` actions scored per
state, ``M`` ensemble members (2: the twin critic), ``H`` hidden width.
"""

from __future__ import annotations

import functools
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG_2 = 0.6931471805599453


class MLP(nn.Module):
    """ReLU MLP: ``(..., in) -> (..., out_dim)``; no activation on the output."""

    hidden_sizes: Sequence[int]
    out_dim: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden_sizes:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out_dim)(x)


def tanh_log_det(pre_tanh: jax.Array) -> jax.Array:
    """``sum_j log(1 - tanh(u_j)^2)`` over the last axis, computed stably.

    Uses ``log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u))``.
    """
    return jnp.sum(2.0 * (LOG_2 - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh)), axis=-1)


def gaussian_log_prob(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Diagonal Gaussian log-density summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


class TanhGaussianActor(nn.Module):
    """Squashed Gaussian policy ``a = tanh(mu + sigma * eps)``.

    ``__call__(obs (..., O)) -> (mean (..., A), log_std (..., A))`` with ``log_std`` clipped to
    ``[log_std_min, log_std_max]``.
    """

    hidden_sizes: Sequence[int]
    act_dim: int
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = MLP(self.hidden_sizes, 2 * self.act_dim)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)


def sample_tanh_gaussian(
    mean: jax.Array, log_std: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample and its log-probability.

    Returns ``action (..., A)`` in (-1, 1) and ``log_prob (...)`` including the tanh log-det.
    """
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    pre_tanh = mean + jnp.exp(log_std) * eps
    log_prob = gaussian_log_prob(pre_tanh, mean, log_std) - tanh_log_det(pre_tanh)
    return jnp.tanh(pre_tanh), log_prob


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def repeat_leading(x: jax.Array, copies: int, trainable: int) -> jax.Array:
    """``broadcast_to(x[None], (copies, *x.shape))`` whose backward sums only the first
    ``trainable`` copies' cotangents, with unrolled adds.

    Used for the critic's shared state projection: copies ``>= trainable`` belong to actions
    scored with frozen critic parameters (the policy term), so they send no gradient to the
    state block. The unrolled adds are also a speed fix: XLA:CPU lowers the plain broadcast's
    gradient (a reduction over a short leading axis) 20-40x slower (measured: 5.8 ms vs 0.1 ms
    for ``(3, 1024, 256)``).
    """
    return jnp.broadcast_to(x[None], (copies, *x.shape))


def _repeat_leading_fwd(x, copies, trainable):
    return repeat_leading(x, copies, trainable), None


def _repeat_leading_bwd(copies, trainable, _, grad):
    total = grad[0] * (trainable > 0)
    for i in range(1, trainable):
        total = total + grad[i]
    return (total,)


repeat_leading.defvjp(_repeat_leading_fwd, _repeat_leading_bwd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def dense_rows(x: jax.Array, kernel: jax.Array, bias: jax.Array, trainable_rows: int) -> jax.Array:
    """``x @ kernel + bias`` for ``x (N, in)`` where only rows ``[0, trainable_rows)`` give
    parameter gradients; every row gets its input gradient.

    This scores actions under frozen parameters (stop-gradient on the weights, as the policy
    loss needs) inside the same matmul as the trainable rows.
    """
    return x @ kernel + bias


def _dense_rows_fwd(x, kernel, bias, trainable_rows):
    return x @ kernel + bias, (x, kernel)


def _dense_rows_bwd(trainable_rows, res, grad):
    x, kernel = res
    grad_x = grad @ kernel.T
    x_t, g_t = x[:trainable_rows], grad[:trainable_rows]
    return grad_x, x_t.T @ g_t, jnp.sum(g_t, axis=0)


dense_rows.defvjp(_dense_rows_fwd, _dense_rows_bwd)


class RowDense(nn.Module):
    """``nn.Dense`` (same parameter names and initialisers) with :func:`dense_rows`'s backward."""

    features: int
    use_bias: bool = True

    @nn.compact
    def __call__(self, x: jax.Array, trainable_rows: int) -> jax.Array:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (x.shape[-1], self.features))
        if not self.use_bias:
            return dense_rows(x, kernel, jnp.zeros((self.features,), x.dtype), trainable_rows)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return dense_rows(x, kernel, bias, trainable_rows)


class SplitCritic(nn.Module):
    """One Q network ``Q(s, a) = MLP([s, a])`` whose first layer is split into a state block and
    an action block, so that ``K`` actions for the same states cost one state projection.

    ``__call__(obs (B, O), actions (K, B, A), trainable=K) -> q (K, B)``. Mathematically identical
    to a ``Dense`` on the concatenation ``[s, a]`` with kernel ``[W_s; W_a]``. Only the first
    ``trainable`` action slots send gradients to the parameters; the others are scored as with
    ``stop_gradient(params)`` (their gradient still reaches the actions).
    """

    hidden_sizes: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, actions: jax.Array, trainable: int | None = None) -> jax.Array:
        first, rest = self.hidden_sizes[0], self.hidden_sizes[1:]
        copies, rows = actions.shape[0], actions.shape[1]
        trainable = copies if trainable is None else trainable
        trainable_rows = trainable * rows
        state_part = nn.Dense(first, name="state_proj")(obs)  # (B, H), includes the bias
        flat_actions = actions.reshape(copies * rows, actions.shape[-1])
        action_part = RowDense(first, use_bias=False, name="action_proj")(flat_actions, trainable_rows)
        x = repeat_leading(state_part, copies, trainable).reshape(copies * rows, first)
        x = nn.relu(x + action_part)  # flat rows: faster weight gradients on XLA:CPU
        for i, width in enumerate(rest):
            x = nn.relu(RowDense(width, name=f"hidden_{i + 1}")(x, trainable_rows))
        return RowDense(1, name="out")(x, trainable_rows)[:, 0].reshape(copies, rows)


class CriticEnsemble(nn.Module):
    """``num_members`` independent :class:`SplitCritic` s with stacked parameters (``nn.vmap``).

    ``__call__(obs (B, O), actions (K, B, A) or (B, A), trainable=None) -> q (M, K, B)`` (or
    ``(M, B)`` when a single action per state is given); ``trainable`` as in :class:`SplitCritic`.
    """

    hidden_sizes: Sequence[int]
    num_members: int = 2

    @nn.compact
    def __call__(self, obs: jax.Array, actions: jax.Array, trainable: int | None = None) -> jax.Array:
        single = actions.ndim == obs.ndim
        if single:
            actions = actions[None]
        ensemble = nn.vmap(
            SplitCritic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=(None, None, None),
            out_axes=0,
            axis_size=self.num_members,
        )(self.hidden_sizes, name="members")
        q = ensemble(obs, actions, trainable)
        return q[:, 0] if single else q


class Temperature(nn.Module):
    """Entropy temperature: holds ``log_alpha``; ``__call__() -> alpha``."""

    initial_alpha: float = 1.0

    @nn.compact
    def __call__(self) -> jax.Array:
        log_alpha = self.param(
            "log_alpha", lambda _: jnp.asarray(jnp.log(self.initial_alpha), jnp.float32)
        )
        return jnp.exp(log_alpha)
