"""Flax modules for HACO: MLP, tanh-Gaussian actor, twin critic ensemble, temperature.

Shapes: ``B`` batch rows, ``O`` observation dim, ``A`` action dim, ``K`` actions scored per
state, ``M`` ensemble members (2: the twin critic), ``H`` hidden width, ``N`` columns of a
feature-major activation.

**Layout and precision.** Inside the networks, activations are *feature-major*: ``(features,
N)``, with the rows of the batch along the last axis, and every dense layer stores its weight as
``weight (out, in)`` (the PyTorch ``Linear`` layout, not flax ``Dense``'s ``kernel (in, out)``).
With this layout every matrix product of the forward and the backward pass has its contracted
dimension last in the left operand, the form XLA:CPU's fast (YNNPACK / AMX) kernels take in
bfloat16; the batch-major form needs a transposed activation for every weight gradient, which
XLA either runs on a slow path or copies (measured in ``../shared/notes/perf-cpu-bf16.md``).

``compute_dtype`` (``jnp.bfloat16`` or ``jnp.float32``) is the dtype of the *operands* of every
product, forward and backward; products always accumulate and return float32, and parameters,
biases, activations functions, losses and optimizer state stay float32. Public module calls
take and return batch-major float32 arrays.
"""

from __future__ import annotations

import functools
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

LOG_2 = 0.6931471805599453
DTYPES = {"bfloat16": jnp.bfloat16, "float32": jnp.float32}
SMALL_INNER = 8  # a product with fewer input features than this is written as multiply-adds


def tanh_log_det(pre_tanh: jax.Array) -> jax.Array:
    """``sum_j log(1 - tanh(u_j)^2)`` over the last axis, computed stably.

    Uses ``log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u))``.
    """
    return jnp.sum(2.0 * (LOG_2 - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh)), axis=-1)


def gaussian_log_prob(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Diagonal Gaussian log-density summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def sample_tanh_gaussian(
    mean: jax.Array, log_std: jax.Array, noise: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised ``a = tanh(mean + exp(log_std) * noise)`` and ``log pi(a)``.

    ``mean``, ``log_std``, ``noise`` (..., A) -> action (..., A) in (-1, 1), log_prob (...),
    including the tanh change-of-variables term. The one tanh-Gaussian sampler of the project.
    """
    pre_tanh = mean + jnp.exp(log_std) * noise
    # The standardised sample is ``noise`` itself: using it (rather than (pre - mean) / std)
    # avoids f32 cancellation when std is tiny next to the mean.
    gauss = jnp.sum(-0.5 * noise * noise - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)
    return jnp.tanh(pre_tanh), gauss - tanh_log_det(pre_tanh)


# ------------------------------------------------------------------------------ products
def _product(lhs: jax.Array, rhs: jax.Array, rhs_contract: int, dtype) -> jax.Array:
    """``lhs (P, I) . rhs`` contracting ``lhs``'s last axis with ``rhs`` axis ``rhs_contract``
    (0: ``rhs (I, Q)``; 1: ``rhs (Q, I)``), operands cast to ``dtype``, float32 result (P, Q).

    A one-row ``lhs`` is padded to two rows: XLA:CPU runs a one-row bf16 product on a 3x slower
    path (measured for the critics' output layer).
    """
    one_row = lhs.shape[0] == 1
    if one_row:
        lhs = jnp.concatenate([lhs, jnp.zeros_like(lhs)], axis=0)
    out = jax.lax.dot_general(
        lhs.astype(dtype), rhs.astype(dtype), (((1,), (rhs_contract,)), ((), ())),
        preferred_element_type=jnp.float32,
    )
    return out[:1] if one_row else out


def _small_product(weight: jax.Array, x: jax.Array) -> jax.Array:
    """``weight (P, I) @ x (I, N)`` for a tiny ``I`` as float32 multiply-adds (a dot with an
    inner dimension of 2 runs at 1-3 GFLOP/s on XLA:CPU)."""
    out = weight[:, 0:1] * x[0:1]
    for i in range(1, weight.shape[1]):
        out = out + weight[:, i : i + 1] * x[i : i + 1]
    return out


def transposed_copy(matrix: jax.Array) -> jax.Array:
    """``matrix.T`` (2-D) as a physical copy that XLA cannot fold into the next product.

    XLA's simplifier rewrites ``dot(transpose(w), x)`` into a dot that contracts ``w``'s first
    axis, which the bf16 kernels reject (XLA then upcasts the product to f32 and runs it 5x
    slower). A gather with constant indices is not folded. Only used on small weight matrices.
    """
    rows, cols = matrix.shape
    index = np.arange(rows * cols, dtype=np.int32).reshape(rows, cols).T.reshape(-1)
    return matrix.reshape(-1)[index].reshape(cols, rows)


def _columns(x: jax.Array, stop: int, rows: bool) -> jax.Array:
    """The first ``stop`` columns (samples) of a feature-major ``x`` (or rows of a row-major one)."""
    if stop >= x.shape[0 if rows else 1]:
        return x
    return x[:stop] if rows else x[:, :stop]


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5))
def dense(x: jax.Array, weight: jax.Array, bias: jax.Array, trainable: int, dtype: Any,
          rows: bool = False) -> jax.Array:
    """Dense layer ``weight (out, in) @ x + bias[:, None] -> (out, N)`` (feature-major output).

    ``x`` is feature-major ``(in, N)``, or row-major ``(N, in)`` when ``rows`` (the network's
    input: observations straight from the batch, no transpose). The product's operands are cast
    to ``dtype`` in the forward and backward pass, the result is float32. Only the first
    ``trainable`` samples send gradients to ``weight`` and ``bias`` (the others are scored as
    with ``stop_gradient`` on the parameters, as the policy loss needs); every sample gets its
    input gradient. Requires ``in >= SMALL_INNER`` (see :func:`small_dense`).
    """
    return _product(weight, x, 1 if rows else 0, dtype) + bias[:, None]


def _dense_fwd(x, weight, bias, trainable, dtype, rows):
    return dense(x, weight, bias, trainable, dtype, rows), (x.astype(dtype), weight)


def _dense_bwd(trainable, dtype, rows, residuals, grad):
    x, weight = residuals
    if weight.shape[0] < SMALL_INNER:  # grad_x = weight.T @ grad has a tiny inner dimension
        grad_x = _small_product(weight.T, grad)
    else:
        grad_x = _product(transposed_copy(weight), grad, 0, dtype)
    grad_t, x_t = grad[:, :trainable] if trainable < grad.shape[1] else grad, _columns(x, trainable, rows)
    grad_weight = _product(grad_t, x_t, 0 if rows else 1, dtype)  # (out, N) . x^T -> (out, in)
    return grad_x.T if rows else grad_x, grad_weight, jnp.sum(grad_t, axis=1)


dense.defvjp(_dense_fwd, _dense_bwd)


def small_dense(x: jax.Array, weight: jax.Array, bias: jax.Array, trainable: int,
                rows: bool = False) -> jax.Array:
    """:func:`dense` for an input of fewer than ``SMALL_INNER`` features, as float32
    multiply-adds with plain autodiff (samples from ``trainable`` on use ``stop_gradient``
    parameters, so XLA drops the gradients nobody needs)."""
    x_t = x.T if rows else x
    if trainable >= x_t.shape[1]:
        return _small_product(weight, x_t) + bias[:, None]
    frozen = _small_product(jax.lax.stop_gradient(weight), x_t[:, trainable:])
    trained = _small_product(weight, x_t[:, :trainable])
    return jnp.concatenate([trained + bias[:, None], frozen + jax.lax.stop_gradient(bias)[:, None]], axis=1)


def _materialized(x: jax.Array) -> jax.Array:
    """``x``, computed into its own buffer: XLA may neither fuse it into its consumers (a
    transposed read inside a large elementwise loop is slow) nor fold a transpose of it into
    the product that produced it (which then loses its bf16 kernel)."""
    return jax.lax.optimization_barrier(x)


def _contract_first(grad: jax.Array, weight: jax.Array) -> jax.Array:
    """``grad (H, N)``, ``weight (H, I)`` -> ``grad.T @ weight (N, I)`` in float32."""
    return jax.lax.dot_general(grad, weight, (((0,), (0,)), ((), ())), preferred_element_type=jnp.float32)



# ------------------------------------------------------------------------------ modules


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6, 7))
def split_input_layer(obs: jax.Array, actions: jax.Array, state_weight: jax.Array,
                      state_bias: jax.Array, action_weight: jax.Array, trainable: int,
                      action_grad_from: int, dtype: Any) -> jax.Array:
    """The critic's first layer on ``K`` actions per state, sharing one state projection.

    ``obs (B, O)``, ``actions (K * B, A)`` (slot ``k`` in rows ``[k B, (k + 1) B)``),
    ``state_weight (H, O)``, ``state_bias (H,)``, ``action_weight (H, A)`` ->
    pre-activation ``(H, K * B)`` = ``W_s s + b_s + W_a a`` per column, feature-major.

    The state product runs once (operands in ``dtype``, f32 result) and is repeated over the
    slots; the action part (``A`` is tiny) is float32 multiply-adds. Only slots
    ``< trainable`` send gradients to the parameters; only slots ``>= action_grad_from`` get
    an action gradient (the earlier ones are data: their action cotangent is zero).
    """
    return _split_forward(obs, actions, state_weight, state_bias, action_weight, dtype)


def _split_forward(obs, actions, state_weight, state_bias, action_weight, dtype):
    rows, act_dim = obs.shape[0], action_weight.shape[1]
    copies = actions.shape[0] // rows
    state_part = _product(state_weight, obs, 1, dtype) + state_bias[:, None]  # (H, B)
    slots = _materialized(actions.T).reshape(act_dim, 1, copies, rows)  # (A, 1, K, B)
    pre = state_part[:, None, :]  # (H, K, B) by broadcasting: B stays the contiguous axis
    for j in range(act_dim):
        pre = pre + action_weight[:, j, None, None] * slots[j]
    return pre.reshape(pre.shape[0], copies * rows)


def _split_fwd(obs, actions, state_weight, state_bias, action_weight, trainable, action_grad_from, dtype):
    out = _split_forward(obs, actions, state_weight, state_bias, action_weight, dtype)
    return out, (obs.astype(dtype), actions, state_weight, action_weight)


def _slot_sum(grad: jax.Array, rows: int, start: int, stop: int) -> jax.Array:
    """Sum of the column blocks ``[start, stop)`` of width ``rows`` (unrolled adds: XLA:CPU
    lowers a reduction over a short axis 20-40x slower)."""
    total = grad[:, start * rows : (start + 1) * rows]
    for i in range(start + 1, stop):
        total = total + grad[:, i * rows : (i + 1) * rows]
    return total


def _split_bwd(trainable, action_grad_from, dtype, residuals, grad):
    obs, actions, state_weight, action_weight = residuals
    rows = obs.shape[0]
    copies = grad.shape[1] // rows
    if trainable:
        trained = _slot_sum(grad, rows, 0, trainable)
        grad_state_weight = _product(trained, obs, 0, dtype)  # (H, B) . (B, O) -> (H, O)
        grad_state_bias = jnp.sum(trained, axis=1)
        # f32: tiny output (H, A), and XLA:CPU has no bf16 kernel for this layout
        grad_action_weight = _product(grad[:, : trainable * rows], actions[: trainable * rows], 0, jnp.float32)
    else:
        grad_state_weight, grad_state_bias = jnp.zeros_like(state_weight), jnp.zeros_like(state_weight[:, 0])
        grad_action_weight = jnp.zeros_like(action_weight)
    first = action_grad_from * rows
    grad_actions = _materialized(_product(transposed_copy(action_weight), grad[:, first:], 0, dtype)).T
    if first:
        grad_actions = jnp.concatenate([jnp.zeros_like(actions[:first]), grad_actions], axis=0)
    grad_obs = _contract_first(_slot_sum(grad, rows, 0, copies), state_weight)  # unused: XLA drops it
    return grad_obs, grad_actions, grad_state_weight, grad_state_bias, grad_action_weight


split_input_layer.defvjp(_split_fwd, _split_bwd)


class Dense(nn.Module):
    """Feature-major dense layer (:func:`dense`): ``x (in, N)`` (or ``(N, in)`` with
    ``rows=True``) ``-> (out, N)``.

    Parameters ``weight (out, in)`` (LeCun-normal, fan-in ``in``) and ``bias (out,)`` (zeros),
    both float32; ``compute_dtype`` is the dtype of the product's operands.
    """

    features: int
    use_bias: bool = True
    compute_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, trainable: int | None = None, rows: bool = False) -> jax.Array:
        in_dim, samples = (x.shape[1], x.shape[0]) if rows else x.shape
        init = nn.initializers.lecun_normal(in_axis=-1, out_axis=-2)
        weight = self.param("weight", init, (self.features, in_dim))
        bias = (self.param("bias", nn.initializers.zeros_init(), (self.features,)) if self.use_bias
                else jnp.zeros((self.features,), jnp.float32))
        trainable = samples if trainable is None else trainable
        if in_dim < SMALL_INNER:
            return small_dense(x, weight, bias, trainable, rows)
        return dense(x, weight, bias, trainable, self.compute_dtype, rows)


class MLP(nn.Module):
    """ReLU MLP on feature-major inputs: ``(in, N) -> (out_dim, N)``; no output activation."""

    hidden_sizes: Sequence[int]
    out_dim: int
    compute_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, rows: bool = False) -> jax.Array:
        """``rows``: ``x`` is row-major ``(N, in)`` (the first layer reads it without a transpose)."""
        for width in self.hidden_sizes:
            x = nn.relu(Dense(width, compute_dtype=self.compute_dtype)(x, rows=rows))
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
        x = nn.relu(split_input_layer(obs, actions, state_weight, state_bias, action_weight,
                                      trainable, action_grad_from, dtype))
        for i, width in enumerate(rest):
            x = nn.relu(Dense(width, compute_dtype=dtype, name=f"hidden_{i + 1}")(x, trainable_cols))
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
    def __call__(self, obs: jax.Array, actions: jax.Array, trainable: int | None = None,
                 action_grad_from: int = 0) -> jax.Array:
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
        log_alpha = self.param(
            "log_alpha", lambda _: jnp.asarray(jnp.log(self.initial_alpha), jnp.float32)
        )
        return jnp.exp(log_alpha)
