"""Behaviour cloning (BC) on HACO's tanh-Gaussian actor: the paper's IL reference row.

Loss (``BCConfig.loss``, :func:`haco_jax.losses.bc_row_losses`):

* ``"mle"`` (default): maximum likelihood of the expert action under the squashed Gaussian,
  ``-log pi(a|s)`` with ``a`` clipped to ``±(1 - 1e-6)`` and ``u = atanh(a)``:
  ``-log N(u; mu, sigma) + log(1 - tanh(u)^2)``. The log-det term does not depend on the
  parameters, so it only shifts the reported loss (kept so the value is the true NLL). This is
  what a stochastic-policy BC (e.g. RLlib's MARWIL with beta = 0, which the authors used) does.
* ``"mse"``: mean squared error between the mode ``tanh(mu)`` and the expert action; the
  log-std head is left untrained.

Paper defaults (appendix, "BC" table): dataset 36K transitions, batch 32, learning rate 1e-4,
200K SGD steps. A run is ``haco train --method bc --bc.demos runs/demos/expert_36k.npz
--run.total_steps 200000``: the one trainer's offline mode (:mod:`haco_jax.training.offline`, as CQL),
which draws the minibatches from the demo buffer and runs them in ``lax.scan`` blocks of
``update_block`` (:func:`update_many`); it writes the run folder, ``summary.json`` and
``policy.msgpack`` as every method does.

:func:`train_bc` fits BC on arrays in memory instead, drawing the minibatches on device (the
probes of ``experiments/``).

The :class:`BCState` has the fields ``actor``, ``config``, ``act_dim`` and ``obs_dim``, so
:func:`haco_jax.train_state.act` and :func:`haco_jax.evaluation.rollout.haco_policy` work on it.
"""

from __future__ import annotations

import functools
from typing import Optional

import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from haco_jax.config import BCConfig
from haco_jax.learners.base import OfflineLearner, Pure
from haco_jax.losses import bc_row_losses
from haco_jax.networks import TanhGaussianActor
from haco_jax.train_state import jitted_updates, networks, train_state

#: The buffer fields of a BC batch: the state and the demonstrated (executed) action.
BATCH_KEYS = ("obs", "behavior_action")


@struct.dataclass
class BCState:
    step: jax.Array
    rng: jax.Array
    actor: TrainState
    config: BCConfig = struct.field(pytree_node=False)
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def _actor(config: BCConfig, act_dim: int) -> TanhGaussianActor:
    return networks(config, act_dim)[0]


def create(config: BCConfig, obs_dim: int, act_dim: int, seed: int) -> BCState:
    k_actor, k_rng = jax.random.split(jax.random.PRNGKey(seed))
    params = _actor(config, act_dim).init(k_actor, jnp.zeros((1, obs_dim), jnp.float32))
    return BCState(
        step=jnp.zeros((), jnp.int32),
        rng=k_rng,
        actor=train_state(_actor(config, act_dim), params, optax.adam(config.lr)),
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
    )


def bc_loss(params, actor: TanhGaussianActor, obs: jax.Array, action: jax.Array, loss: str):
    """Mean BC loss over the batch (see the module docstring); returns (loss, metrics)."""
    rows, sq_err = bc_row_losses(params, actor, obs, action, loss)
    value, mse = jnp.mean(rows), jnp.mean(sq_err)
    return value, {"bc/loss": value, "bc/mse": mse}


def _fit(state: BCState, obs: jax.Array, action: jax.Array, rng: jax.Array):
    """One gradient step on the rows ``obs (B, O)``, ``action (B, A)``; ``rng`` becomes the state's."""
    config = state.config
    (_, metrics), grads = jax.value_and_grad(bc_loss, has_aux=True)(
        state.actor.params, _actor(config, state.act_dim), obs, action, config.loss
    )
    return state.replace(step=state.step + 1, rng=rng, actor=state.actor.apply_gradients(grads=grads)), metrics


def _batch_step(state: BCState, batch):
    """The trainer's step: one gradient step on a batch of :data:`BATCH_KEYS` rows."""
    return _fit(state, batch["obs"], batch["behavior_action"], state.rng)


update, update_many = jitted_updates(_batch_step, BATCH_KEYS)


def _step(state: BCState, obs_all: jax.Array, act_all: jax.Array):
    """:func:`train_bc`'s step: a minibatch of ``batch_size`` rows drawn on device from the whole data set."""
    rng, k = jax.random.split(state.rng)
    idx = jax.random.randint(k, (state.config.batch_size,), 0, obs_all.shape[0])
    return _fit(state, obs_all[idx], act_all[idx], rng)


@functools.partial(jax.jit, static_argnames=("steps",))
def _train_block(state: BCState, obs_all: jax.Array, act_all: jax.Array, steps: int):
    def body(s, _):
        return _step(s, obs_all, act_all)

    state, metrics = jax.lax.scan(body, state, None, length=steps)
    return state, jax.tree_util.tree_map(jnp.mean, metrics)


def train_bc(
    obs: np.ndarray,
    action: np.ndarray,
    config: BCConfig,
    steps: int,
    seed: int = 0,
    history: Optional[list] = None,
) -> BCState:
    """Fit BC on ``obs (N, O)``, ``action (N, A)`` (e.g. the rows of :func:`haco_jax.buffer.load_demos`) for
    ``steps`` gradient steps, in jitted blocks of ``config.update_block``; deterministic given
    ``seed``. If ``history`` is a list, one dict ``{"step", "bc/loss", "bc/mse"}`` (means over
    the block) is appended per block."""
    obs, action = np.asarray(obs, np.float32), np.asarray(action, np.float32)
    state = create(config, obs.shape[1], action.shape[1], seed)
    return fit(state, obs, action, steps, history)[0]


def fit(state: BCState, obs, action, steps: int, history: Optional[list] = None) -> tuple:
    """``steps`` more gradient steps of ``state`` on ``obs (N, O)``, ``action (N, A)`` (minibatches
    drawn on device), in jitted blocks of ``state.config.update_block``; returns ``(state, the last
    block's mean metrics as floats)``. ``history``: as :func:`train_bc`'s."""
    obs_d, act_d = jnp.asarray(obs, jnp.float32), jnp.asarray(action, jnp.float32)
    metrics, done = {}, 0
    while done < steps:
        block = min(state.config.update_block, steps - done)
        state, metrics = _train_block(state, obs_d, act_d, block)
        metrics = {k: float(v) for k, v in metrics.items()}
        done += block
        if history is not None:
            history.append({"step": done, **metrics})
    return state, metrics


# ------------------------------------------------------------------- the trainer's learner
class BCLearner(OfflineLearner):
    """Behaviour cloning, offline on the demo buffer ``config.demos`` (:mod:`haco_jax.learners.bc`)."""

    method = "bc"
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("bc/loss", "bc/mse")
