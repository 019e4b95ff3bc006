"""Flax modules for HACO: MLP, tanh-Gaussian actor, twin critic ensemble, temperature.

Shapes: ``B`` batch rows, ``O`` observation dim, ``A`` action dim, ``K`` actions scored per
state, ``M`` ensemble members (2: the twin critic), ``H`` hidden width, ``N`` columns of a
feature-major activation.

**Layout and precision** (:mod:`haco_jax.layers`): inside the networks, activations are
feature-major ``(features, N)`` and every dense layer stores ``weight (out, in)`` (PyTorch's
``Linear`` layout, not flax ``Dense``'s ``kernel (in, out)``), so that every product takes
XLA:CPU's bf16 kernels. ``compute_dtype`` (``jnp.bfloat16`` or ``jnp.float32``) is the dtype
of every product's operands, forward and backward, and of the hidden activations; products
accumulate in float32, and parameters, outputs, losses and optimizer state are float32. Public
module calls take and return batch-major float32 arrays.
"""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from haco_jax.layers import SMALL_INNER, dense, small_dense, split_input_layer

LOG_2 = 0.6931471805599453
DTYPES = {"bfloat16": jnp.bfloat16, "float32": jnp.float32}


def tanh_log_det(pre_tanh: jax.Array) -> jax.Array:
    """``sum_j log(1 - tanh(u_j)^2)`` over the last axis, computed stably.

    Uses ``log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u))``.
    """
    return jnp.sum(2.0 * (LOG_2 - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh)), axis=-1)


def gaussian_log_prob(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Diagonal Gaussian log-density summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def sample_tanh_gaussian(mean: jax.Array, log_std: jax.Array, noise: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Reparameterised ``a = tanh(mean + exp(log_std) * noise)`` and ``log pi(a)``.

    ``mean``, ``log_std``, ``noise`` (..., A) -> action (..., A) in (-1, 1), log_prob (...),
    including the tanh change-of-variables term. The one tanh-Gaussian sampler of the project.
    """
    pre_tanh = mean + jnp.exp(log_std) * noise
    # The standardised sample is ``noise`` itself: using it (rather than (pre - mean) / std)
    # avoids f32 cancellation when std is tiny next to the mean.
    gauss = jnp.sum(-0.5 * noise * noise - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)
    return jnp.tanh(pre_tanh), gauss - tanh_log_det(pre_tanh)


#: ``|a|`` bound of an executed action before ``atanh`` (its pre-tanh value stays finite).
ACTION_CLIP = 1.0 - 1e-6


def tanh_gaussian_log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    """``log pi(a)`` (...,) of actions (..., A) under ``tanh(N(mean, exp(log_std)))``: ``a`` clipped
    to ``±ACTION_CLIP``, ``u = atanh(a)``, ``log N(u) - sum log(1 - tanh(u)^2)`` (as BC's mle loss)."""
    u = jnp.arctanh(jnp.clip(action, -ACTION_CLIP, ACTION_CLIP))
    return gaussian_log_prob(u, mean, log_std) - tanh_log_det(u)


# ------------------------------------------------------------------------------ modules
class Dense(nn.Module):
    """Feature-major dense layer (:func:`haco_jax.layers.dense`): ``x (in, N)`` (or ``(N, in)``
    with ``rows=True``) ``-> (out, N)``; with ``relu`` the output is ``relu(.)`` in
    ``compute_dtype``, else float32.

    Parameters ``weight (out, in)`` (LeCun-normal, fan-in ``in``) and ``bias (out,)`` (zeros),
    both float32; ``compute_dtype`` is the dtype of the product's operands.
    """

    features: int
    relu: bool = False
    compute_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, trainable: int | None = None, rows: bool = False) -> jax.Array:
        in_dim, samples = (x.shape[1], x.shape[0]) if rows else x.shape
        init = nn.initializers.lecun_normal(in_axis=-1, out_axis=-2)
        weight = self.param("weight", init, (self.features, in_dim))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        trainable = samples if trainable is None else trainable
        layer = small_dense if in_dim < SMALL_INNER else dense
        return layer(x, weight, bias, trainable, self.compute_dtype, rows, self.relu)


class MLP(nn.Module):
    """ReLU MLP: ``(in, N)`` (or ``(N, in)`` with ``rows=True``) ``-> (out_dim, N)`` float32,
    feature-major; no output activation."""

    hidden_sizes: Sequence[int]
    out_dim: int
    compute_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, rows: bool = False) -> jax.Array:
        for width in self.hidden_sizes:
            x = Dense(width, relu=True, compute_dtype=self.compute_dtype)(x, rows=rows)
            rows = False
        return Dense(self.out_dim, compute_dtype=self.compute_dtype)(x, rows=rows)


class TanhGaussianActor(nn.Module):
    """Squashed Gaussian policy ``a = tanh(mu + sigma * eps)``.

    ``__call__(obs (B, O) or (O,)) -> (mean, log_std)`` each ``(B, A)`` or ``(A,)``, with
    ``log_std`` clipped to ``[log_std_min, log_std_max]``.
    """

    hidden_sizes: Sequence[int]
    act_dim: int
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    compute_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        single = obs.ndim == 1
        obs = obs[None] if single else obs
        out = MLP(self.hidden_sizes, 2 * self.act_dim, self.compute_dtype)(obs, rows=True).T  # (B, 2A)
        out = out[0] if single else out
        mean, log_std = out[..., : self.act_dim], out[..., self.act_dim :]
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)


class SplitCritic(nn.Module):
    """One Q network ``Q(s, a) = MLP([s, a])`` whose first layer is split into a state block and
    an action block, so that ``K`` actions for the same states cost one state projection.

    ``__call__(obs (B, O), actions (K * B, A), trainable) -> q (K * B,)``, the ``K`` action
    slots one after the other (activations inside are feature-major). Mathematically identical to a dense layer on the
    concatenation ``[s, a]`` with weight ``[W_s, W_a]``. Only the first ``trainable`` slots send
    gradients to the parameters; the others are scored as with ``stop_gradient(params)`` (their
    gradient still reaches the actions). Slots before ``action_grad_from`` are data: no
    gradient is computed for their actions (it is returned as zero).
    """

    hidden_sizes: Sequence[int]
    compute_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array, actions: jax.Array, trainable: int, action_grad_from: int = 0) -> jax.Array:
        first, rest = self.hidden_sizes[0], self.hidden_sizes[1:]
        rows = obs.shape[0]
        trainable_cols = trainable * rows
        dtype = self.compute_dtype
        init = nn.initializers.lecun_normal(in_axis=-1, out_axis=-2)  # fan-in: the last axis
        state_weight = self.param("state_proj_weight", init, (first, obs.shape[1]))
        state_bias = self.param("state_proj_bias", nn.initializers.zeros_init(), (first,))
        action_weight = self.param("action_proj_weight", init, (first, actions.shape[1]))
        x = split_input_layer(obs, actions, state_weight, state_bias, action_weight, trainable, action_grad_from, dtype)
        for i, width in enumerate(rest):
            x = Dense(width, relu=True, compute_dtype=dtype, name=f"hidden_{i + 1}")(x, trainable_cols)
        return Dense(1, compute_dtype=dtype, name="out")(x, trainable_cols)[0]


class CriticEnsemble(nn.Module):
    """``num_members`` independent :class:`SplitCritic` s with stacked parameters (``nn.vmap``).

    ``__call__(obs (B, O), actions (K, B, A) or (B, A), trainable=None, action_grad_from=0)
    -> q (M, K, B)`` (or ``(M, B)`` when a single action per state is given); ``trainable``
    (default ``K``) and ``action_grad_from`` as in :class:`SplitCritic`.
    """

    hidden_sizes: Sequence[int]
    num_members: int = 2
    compute_dtype: Any = jnp.float32

    @nn.compact
    def __call__(
        self, obs: jax.Array, actions: jax.Array, trainable: int | None = None, action_grad_from: int = 0
    ) -> jax.Array:
        single = actions.ndim == obs.ndim
        if single:
            actions = actions[None]
        copies, rows, act_dim = actions.shape
        trainable = copies if trainable is None else trainable
        ensemble = nn.vmap(
            SplitCritic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=(None, None, None, None),
            out_axes=0,
            axis_size=self.num_members,
        )(self.hidden_sizes, self.compute_dtype, name="members")
        flat_actions = actions.reshape(copies * rows, act_dim)
        q = ensemble(obs, flat_actions, trainable, action_grad_from).reshape(self.num_members, copies, rows)
        return q[:, 0] if single else q


class Temperature(nn.Module):
    """Entropy temperature: holds ``log_alpha``; ``__call__() -> alpha``."""

    initial_alpha: float = 1.0

    @nn.compact
    def __call__(self) -> jax.Array:
        log_alpha = self.param("log_alpha", lambda _: jnp.asarray(jnp.log(self.initial_alpha), jnp.float32))
        return jnp.exp(log_alpha)
