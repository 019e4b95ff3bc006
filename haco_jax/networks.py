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


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def repeat_leading(x: jax.Array, copies: int) -> jax.Array:
    """``broadcast_to(x[None], (copies, *x.shape))`` whose gradient sums the copies with
    unrolled adds.

    Mathematically the plain broadcast. The custom backward exists for speed: XLA:CPU lowers
    the reduction over a short leading axis that the plain broadcast's gradient produces about
    20-40x slower than ``copies - 1`` element-wise adds (measured: 5.8 ms vs 0.1 ms for
    ``(3, 1024, 256)``), and it sat on the critic's backward path.
    """
    return jnp.broadcast_to(x[None], (copies, *x.shape))


def _repeat_leading_fwd(x, copies):
    return repeat_leading(x, copies), None


def _repeat_leading_bwd(copies, _, grad):
    total = grad[0]
    for i in range(1, copies):
        total = total + grad[i]
    return (total,)


repeat_leading.defvjp(_repeat_leading_fwd, _repeat_leading_bwd)


class SplitCritic(nn.Module):
    """One Q network ``Q(s, a) = MLP([s, a])`` whose first layer is split into a state block and
    an action block, so that ``K`` actions for the same states cost one state projection.

    ``__call__(obs (B, O), actions (K, B, A)) -> q (K, B)``. Mathematically identical to a
    ``Dense`` on the concatenation ``[s, a]`` with kernel ``[W_s; W_a]``.
    """

    hidden_sizes: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, actions: jax.Array) -> jax.Array:
        first, rest = self.hidden_sizes[0], self.hidden_sizes[1:]
        copies, rows = actions.shape[0], actions.shape[1]
        state_part = nn.Dense(first, name="state_proj")(obs)  # (B, H), includes the bias
        action_part = nn.Dense(first, use_bias=False, name="action_proj")(actions)  # (K, B, H)
        x = nn.relu(repeat_leading(state_part, copies) + action_part)
        x = x.reshape(copies * rows, first)  # flat rows: faster weight gradients on XLA:CPU
        for i, width in enumerate(rest):
            x = nn.relu(nn.Dense(width, name=f"hidden_{i + 1}")(x))
        return nn.Dense(1, name="out")(x)[:, 0].reshape(copies, rows)


class CriticEnsemble(nn.Module):
    """``num_members`` independent :class:`SplitCritic` s with stacked parameters (``nn.vmap``).

    ``__call__(obs (B, O), actions (K, B, A) or (B, A)) -> q (M, K, B)`` (or ``(M, B)`` when a
    single action per state is given).
    """

    hidden_sizes: Sequence[int]
    num_members: int = 2

    @nn.compact
    def __call__(self, obs: jax.Array, actions: jax.Array) -> jax.Array:
        single = actions.ndim == obs.ndim
        if single:
            actions = actions[None]
        ensemble = nn.vmap(
            SplitCritic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.num_members,
        )(self.hidden_sizes, name="members")
        q = ensemble(obs, actions)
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
