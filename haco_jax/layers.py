"""Dense layers as pure functions with hand-written backward passes, fast on XLA:CPU in bf16.

Layout: activations are *feature-major*, ``(features, N)`` with the ``N`` samples along the
last axis, and weights are ``(out, in)``. Then every product of the forward and backward pass
contracts the last axis of its left operand, the form XLA:CPU's bf16 (YNNPACK / AMX) kernels
take; the batch-major layout needs a transposed activation for every weight gradient, which XLA
runs on a slow path or copies (measured in ``docs/notes/perf-cpu-bf16.md``).

Precision: ``dtype`` (``jnp.bfloat16`` or ``jnp.float32``) is the dtype of every product's
operands, forward and backward; products accumulate and return float32. Parameters, biases,
bias gradients, and everything outside the products are float32, except the activations
between layers (and their cotangents), which are stored in ``dtype``: they are rounded to it
anyway before entering the next product, and the half-width copies halve the memory traffic
of the elementwise passes. With ``dtype=float32`` every step is plain float32.

Samples ``[0, trainable)`` send gradients to the parameters; the others are scored as with
``stop_gradient`` on the parameters (the policy term of HACO scores its action with frozen
critics inside the same product as the trainable rows). Every sample gets its input gradient.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

SMALL_INNER = 8  # a product with fewer input features than this is written as multiply-adds


# ------------------------------------------------------------------------------ products
def product(lhs: jax.Array, rhs: jax.Array, rhs_contract: int, dtype: Any) -> jax.Array:
    """``lhs (P, I) . rhs`` contracting ``lhs``'s last axis with ``rhs`` axis ``rhs_contract``
    (0: ``rhs (I, Q)``; 1: ``rhs (Q, I)``), operands cast to ``dtype``, float32 result (P, Q).

    A one-row ``lhs`` is padded to two rows: XLA:CPU runs a one-row bf16 product on a 3x slower
    path (measured for the critics' output layer).
    """
    one_row = lhs.shape[0] == 1
    if one_row:
        lhs = jnp.concatenate([lhs, jnp.zeros_like(lhs)], axis=0)
    out = jax.lax.dot_general(
        lhs.astype(dtype),
        rhs.astype(dtype),
        (((1,), (rhs_contract,)), ((), ())),
        preferred_element_type=jnp.float32,
    )
    return out[:1] if one_row else out


def small_product(weight: jax.Array, x: jax.Array) -> jax.Array:
    """``weight (P, I) @ x (I, N)`` for a tiny ``I`` as float32 multiply-adds (a dot with an
    inner dimension of 2 runs at 1-3 GFLOP/s on XLA:CPU)."""
    x = x.astype(jnp.float32)
    out = weight[:, 0:1] * x[0:1]
    for i in range(1, weight.shape[1]):
        out = out + weight[:, i : i + 1] * x[i : i + 1]
    return out


def transposed_copy(matrix: jax.Array) -> jax.Array:
    """``matrix.T`` (2-D) as a physical copy that XLA cannot fold into the next product.

    XLA's simplifier rewrites ``dot(transpose(w), x)`` into a dot that contracts ``w``'s first
    axis, which the bf16 kernels reject (XLA then upcasts the product to f32 and runs it 5x
    slower). A gather with constant indices is not folded. Only used on weight matrices.
    """
    rows, cols = matrix.shape
    index = np.arange(rows * cols, dtype=np.int32).reshape(rows, cols).T.reshape(-1)
    return matrix.reshape(-1)[index].reshape(cols, rows)


def materialized(x: jax.Array) -> jax.Array:
    """``x`` in its own buffer: XLA may neither fuse it into its consumers (a transposed read
    inside a large elementwise loop is slow) nor fold a transpose of it into the product that
    produced it (which then loses its bf16 kernel)."""
    return jax.lax.optimization_barrier(x)


def _contract_first(grad: jax.Array, weight: jax.Array) -> jax.Array:
    """``grad (H, N)``, ``weight (H, I)`` -> ``grad.T @ weight (N, I)`` in float32."""
    return jax.lax.dot_general(
        grad.astype(jnp.float32), weight, (((0,), (0,)), ((), ())), preferred_element_type=jnp.float32
    )


def _leading_samples(x: jax.Array, stop: int, rows: bool) -> jax.Array:
    """The first ``stop`` samples of ``x``: columns of a feature-major ``x``, rows of a
    row-major one."""
    if stop >= x.shape[0 if rows else 1]:
        return x
    return x[:stop] if rows else x[:, :stop]


def _relu_out(y: jax.Array, relu: bool, dtype: Any) -> jax.Array:
    """The layer output: ``relu(y)`` stored in ``dtype``, or ``y`` as float32."""
    return jnp.maximum(y, 0.0).astype(dtype) if relu else y


def _relu_grad(grad: jax.Array, out: jax.Array, relu: bool) -> jax.Array:
    """Cotangent of the pre-activation: masked where the ReLU output is 0 (``out > 0`` iff
    the pre-activation is, also after rounding to bf16, whose exponent range is float32's)."""
    return jnp.where(out > 0, grad, jnp.zeros((), grad.dtype)) if relu else grad


# ------------------------------------------------------------------------------ dense
@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5, 6))
def dense(
    x: jax.Array, weight: jax.Array, bias: jax.Array, trainable: int, dtype: Any, rows: bool = False, relu: bool = False
) -> jax.Array:
    """``act(weight (out, in) @ x + bias[:, None]) -> (out, N)``, feature-major output.

    ``x`` is feature-major ``(in, N)``, or row-major ``(N, in)`` when ``rows`` (a network's
    input, read straight from the batch without a transpose). With ``relu`` the output is
    ``relu(.)`` in ``dtype``; without, the float32 affine output. Requires ``in >=
    SMALL_INNER`` (:func:`small_dense` covers tiny inputs). ``trainable``: see the module doc.
    """
    return _relu_out(product(weight, x, 1 if rows else 0, dtype) + bias[:, None], relu, dtype)


def _dense_fwd(x, weight, bias, trainable, dtype, rows, relu):
    out = dense(x, weight, bias, trainable, dtype, rows, relu)
    token = jnp.zeros((0,), x.dtype)  # remembers x's dtype for its cotangent
    return out, (x.astype(dtype), weight, out if relu else None, token)


def _dense_bwd(trainable, dtype, rows, relu, residuals, grad):
    x, weight, out, token = residuals
    grad = _relu_grad(grad, out, relu)
    grad_c = grad.astype(dtype)  # one cast, then slices of the narrow copy
    if weight.shape[0] < SMALL_INNER:  # weight.T @ grad has a tiny inner dimension
        grad_x = small_product(weight.T, grad)
    else:
        grad_x = product(transposed_copy(weight), grad_c, 0, dtype)
    grad_c_t, x_t = _leading_samples(grad_c, trainable, rows=False), _leading_samples(x, trainable, rows)
    if 1 < weight.shape[0] < SMALL_INNER and not rows:
        # few outputs: x (in, N) . grad^T (N, out): XLA upcasts this bf16 product with grad
        # (a few rows) on the left; one row is padded to two instead (see product)
        grad_weight = materialized(product(x_t, materialized(grad_c_t.T), 0, dtype)).T
    else:
        grad_weight = product(grad_c_t, x_t, 0 if rows else 1, dtype)  # (out, N) . x^T -> (out, in)
    grad_bias = jnp.sum(_leading_samples(grad, trainable, rows=False).astype(jnp.float32), axis=1)
    grad_x = grad_x.T if rows else grad_x
    return grad_x.astype(token.dtype), grad_weight, grad_bias


dense.defvjp(_dense_fwd, _dense_bwd)


def small_dense(
    x: jax.Array, weight: jax.Array, bias: jax.Array, trainable: int, dtype: Any, rows: bool = False, relu: bool = False
) -> jax.Array:
    """:func:`dense` for fewer than ``SMALL_INNER`` input features: float32 multiply-adds with
    plain autodiff (samples from ``trainable`` on see ``stop_gradient`` parameters)."""
    x_t = x.T if rows else x
    if trainable >= x_t.shape[1]:
        y = small_product(weight, x_t) + bias[:, None]
    else:
        frozen_w, frozen_b = jax.lax.stop_gradient(weight), jax.lax.stop_gradient(bias)
        y = jnp.concatenate(
            [
                small_product(weight, x_t[:, :trainable]) + bias[:, None],
                small_product(frozen_w, x_t[:, trainable:]) + frozen_b[:, None],
            ],
            axis=1,
        )
    return _relu_out(y, relu, dtype)


# ------------------------------------------------------------------------------ critic input
@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6, 7))
def split_input_layer(
    obs: jax.Array,
    actions: jax.Array,
    state_weight: jax.Array,
    state_bias: jax.Array,
    action_weight: jax.Array,
    trainable: int,
    action_grad_from: int,
    dtype: Any,
) -> jax.Array:
    """A critic's first layer ``relu(W_s s + b_s + W_a a)`` on ``K`` actions per state, sharing
    one state projection.

    ``obs (B, O)``, ``actions (K * B, A)`` (slot ``k`` in rows ``[k B, (k + 1) B)``),
    ``state_weight (H, O)``, ``state_bias (H,)``, ``action_weight (H, A)`` -> ``(H, K * B)`` in
    ``dtype``, feature-major. The state product runs once and is broadcast over the slots; the
    action part (``A`` is tiny) is float32 multiply-adds. Slots ``< trainable`` send gradients
    to the parameters; slots ``>= action_grad_from`` get an action gradient, the earlier ones
    are data and get zero.
    """
    rows, act_dim = obs.shape[0], action_weight.shape[1]
    copies = actions.shape[0] // rows
    state_part = product(state_weight, obs, 1, dtype) + state_bias[:, None]  # (H, B)
    slots = materialized(actions.T).reshape(act_dim, 1, copies, rows)  # (A, 1, K, B)
    pre = state_part[:, None, :]  # (H, K, B) by broadcasting: B stays the contiguous axis
    for j in range(act_dim):
        pre = pre + action_weight[:, j, None, None] * slots[j]
    return _relu_out(pre.reshape(pre.shape[0], copies * rows), True, dtype)


def _split_fwd(obs, actions, state_weight, state_bias, action_weight, trainable, action_grad_from, dtype):
    out = split_input_layer(obs, actions, state_weight, state_bias, action_weight, trainable, action_grad_from, dtype)
    token = jnp.zeros((0,), obs.dtype)  # remembers obs's dtype for its cotangent
    return out, (obs.astype(dtype), actions, state_weight, action_weight, out, token)


def _slot_sum(grad: jax.Array, rows: int, start: int, stop: int) -> jax.Array:
    """Float32 sum of the column blocks ``[start, stop)`` of width ``rows`` (unrolled adds:
    XLA:CPU lowers a reduction over a short axis 20-40x slower)."""
    total = grad[:, start * rows : (start + 1) * rows].astype(jnp.float32)
    for i in range(start + 1, stop):
        total = total + grad[:, i * rows : (i + 1) * rows]
    return total


def _split_bwd(trainable, action_grad_from, dtype, residuals, grad):
    obs, actions, state_weight, action_weight, out, token = residuals
    grad = _relu_grad(grad, out, True)
    rows = obs.shape[0]
    copies = grad.shape[1] // rows
    if trainable:
        trained = _slot_sum(grad, rows, 0, trainable)
        grad_state_weight = product(trained, obs, 0, dtype)  # (H, B) . (B, O) -> (H, O)
        grad_state_bias = jnp.sum(trained, axis=1)
        grad_action_weight = product(grad[:, : trainable * rows], actions[: trainable * rows], 0, dtype)
    else:
        grad_state_weight, grad_state_bias = jnp.zeros_like(state_weight), jnp.zeros(state_weight.shape[:1])
        grad_action_weight = jnp.zeros_like(action_weight)
    first = action_grad_from * rows
    grad_actions = materialized(product(transposed_copy(action_weight), grad[:, first:], 0, dtype)).T
    if first:
        grad_actions = jnp.concatenate([jnp.zeros_like(actions[:first]), grad_actions], axis=0)
    grad_obs = _contract_first(_slot_sum(grad, rows, 0, copies), state_weight)  # unused: XLA drops it
    return grad_obs.astype(token.dtype), grad_actions, grad_state_weight, grad_state_bias, grad_action_weight


split_input_layer.defvjp(_split_fwd, _split_bwd)
