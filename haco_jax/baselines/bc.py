"""Behaviour cloning (BC) on HACO's tanh-Gaussian actor: the paper's IL reference row.

Loss (``BCConfig.loss``):

* ``"mle"`` (default): maximum likelihood of the expert action under the squashed Gaussian,
  ``-log pi(a|s)`` with ``a`` clipped to ``±(1 - 1e-6)`` and ``u = atanh(a)``:
  ``-log N(u; mu, sigma) + log(1 - tanh(u)^2)``. The log-det term does not depend on the
  parameters, so it only shifts the reported loss (kept so the value is the true NLL). This is
  what a stochastic-policy BC (e.g. RLlib's MARWIL with beta = 0, which the authors used) does.
* ``"mse"``: mean squared error between the mode ``tanh(mu)`` and the expert action; the
  log-std head is left untrained.

Paper defaults (appendix, "BC" table): dataset 36K transitions, batch 32, learning rate 1e-4,
200K SGD steps. Gradient steps run in jitted ``lax.scan`` blocks that draw their minibatches on
device from the whole dataset, so training is deterministic given ``seed``.

The returned :class:`BCState` has the fields ``actor``, ``config``, ``act_dim`` and ``obs_dim``,
so :func:`haco_jax.train_state.act` and :func:`haco_jax.evaluate.haco_policy` work on it.

CLI (train on a demo buffer, evaluate on the test split, write ``<out>/summary.json`` and the
actor, ``<out>/policy.msgpack``: :mod:`haco_jax.policy_file`, ``haco eval --policy``)::

    python -m haco_jax.baselines.bc --demos runs/demos/expert_36k.npz --out runs/bc-s0 --seed 0

Every :class:`~haco_jax.config.BCConfig` field is a flag ``--bc.<field>`` (``--bc.steps 200000
--bc.batch_size 32 --bc.hidden_sizes 256,256``), as ``haco train``'s ``--<section>.<field>``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import sys
import time
from typing import Any, Optional

import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from haco_jax.config import BCConfig
from haco_jax.networks import TanhGaussianActor, gaussian_log_prob, tanh_log_det
from haco_jax.train_state import networks, train_state

ACTION_CLIP = 1.0 - 1e-6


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


def bc_row_losses(params, actor: TanhGaussianActor, obs: jax.Array, action: jax.Array, loss: str):
    """Per-row BC losses ``(B,)`` and per-row squared errors of the mode ``(B,)`` (the loss of
    row ``i`` is its NLL for ``"mle"``, its squared error for ``"mse"``)."""
    mean, log_std = actor.apply(params, obs)
    target = jnp.clip(action, -ACTION_CLIP, ACTION_CLIP)
    sq_err = jnp.sum((jnp.tanh(mean) - target) ** 2, axis=-1)
    if loss == "mse":
        return sq_err, sq_err
    u = jnp.arctanh(target)
    return -(gaussian_log_prob(u, mean, log_std) - tanh_log_det(u)), sq_err


def bc_loss(params, actor: TanhGaussianActor, obs: jax.Array, action: jax.Array, loss: str):
    """Mean BC loss over the batch (see the module docstring); returns (loss, metrics)."""
    rows, sq_err = bc_row_losses(params, actor, obs, action, loss)
    value, mse = jnp.mean(rows), jnp.mean(sq_err)
    return value, {"bc/loss": value, "bc/mse": mse}


def _step(state: BCState, obs_all: jax.Array, act_all: jax.Array):
    config = state.config
    rng, k = jax.random.split(state.rng)
    idx = jax.random.randint(k, (config.batch_size,), 0, obs_all.shape[0])
    (_, metrics), grads = jax.value_and_grad(bc_loss, has_aux=True)(
        state.actor.params, _actor(config, state.act_dim), obs_all[idx], act_all[idx], config.loss
    )
    actor = state.actor.apply_gradients(grads=grads)
    return state.replace(step=state.step + 1, rng=rng, actor=actor), metrics


@functools.partial(jax.jit, static_argnames=("steps",))
def _train_block(state: BCState, obs_all: jax.Array, act_all: jax.Array, steps: int):
    def body(s, _):
        return _step(s, obs_all, act_all)

    state, metrics = jax.lax.scan(body, state, None, length=steps)
    return state, jax.tree_util.tree_map(jnp.mean, metrics)


def dataset_arrays(dataset: Any, action_key: str = "behavior_action") -> tuple[np.ndarray, np.ndarray]:
    """``(obs, action)`` float32 arrays from a ReplayBuffer, a ``.npz`` path or a dict."""
    from haco_jax.buffer import ReplayBuffer

    if isinstance(dataset, (str, os.PathLike)):
        dataset = ReplayBuffer.load(dataset)
    if isinstance(dataset, ReplayBuffer):
        n = dataset.size
        return dataset.data["obs"][:n].astype(np.float32), dataset.data[action_key][:n].astype(np.float32)
    obs = np.asarray(dataset["obs"], np.float32)
    action = np.asarray(dataset[action_key] if action_key in dataset else dataset["action"], np.float32)
    if obs.ndim != 2 or action.ndim != 2 or len(obs) != len(action) or len(obs) == 0:
        raise ValueError(f"dataset needs (N, O) obs and (N, A) actions, got {obs.shape} and {action.shape}")
    return obs, action


def train_bc(
    dataset: Any,
    config: Optional[BCConfig] = None,
    steps: Optional[int] = None,
    seed: int = 0,
    history: Optional[list] = None,
    progress: bool = False,
) -> BCState:
    """Fit BC on ``dataset`` (ReplayBuffer / ``.npz`` path / dict with ``obs`` and
    ``behavior_action`` or ``action``) with ``config`` (default ``BCConfig()``) for ``steps``
    gradient steps (default ``config.steps``).

    If ``history`` is a list, one dict ``{"step", "bc/loss", "bc/mse"}`` (means over the block)
    is appended per scan block.
    """
    config = BCConfig() if config is None else config
    obs, action = dataset_arrays(dataset)
    steps = config.steps if steps is None else int(steps)
    state = create(config, obs.shape[1], action.shape[1], seed)
    obs_d, act_d = jnp.asarray(obs), jnp.asarray(action)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc="bc", unit="step", dynamic_ncols=True)
    done = 0
    while done < steps:
        block = min(config.scan_block, steps - done)
        state, metrics = _train_block(state, obs_d, act_d, block)
        done += block
        if history is not None:
            history.append({"step": done, **{k: float(v) for k, v in metrics.items()}})
        if bar is not None:
            bar.update(block)
            bar.set_postfix(loss=f"{float(metrics['bc/loss']):.3f}", refresh=False)
    if bar is not None:
        bar.close()
    return state


# ---------------------------------------------------------------------------------- CLI
def main(argv=None) -> int:
    from haco_jax.cli import CLIError, Parser, add_config_flags, config_from_flags
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.evaluate import TEST_KEYS, evaluate, haco_policy
    from haco_jax.policy_file import POLICY_FILE, save_policy

    p = Parser(
        prog="python -m haco_jax.baselines.bc", description="Train BC on expert demos and evaluate it on test scenes."
    )
    p.add_argument("--demos", required=True, help="ReplayBuffer .npz (experiments/collect_demos.py)")
    p.add_argument("--out", required=True, help="output folder (summary.json, config.json, losses.json)")
    p.add_argument("--seed", type=int, default=0, help="seeds the initial actor and the minibatches (default: 0)")
    p.add_argument("--eval-episodes", type=int, default=50, help="test scenes of the final evaluation (default: 50)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_flags(p, {"bc": BCConfig})
    try:
        args = p.parse_args(argv)
        config = config_from_flags(args, "bc", BCConfig)
    except CLIError as err:
        print(f"{p.prog}: error: {err}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    obs, action = dataset_arrays(args.demos)
    with open(os.path.join(args.out, "config.json"), "w") as f:
        json.dump(
            {
                "bc": dataclasses.asdict(config),
                "demos": os.path.abspath(args.demos),
                "dataset_size": int(len(obs)),
                "seed": args.seed,
            },
            f,
            indent=2,
        )
    start = time.perf_counter()
    history: list = []
    state = train_bc(
        {"obs": obs, "action": action}, config, seed=args.seed, history=history, progress=not args.no_progress
    )
    train_s = time.perf_counter() - start
    save_policy(
        os.path.join(args.out, POLICY_FILE),
        state,
        "bc",
        EnvConfig(),
        {"gradient_steps": int(config.steps), "dataset_size": int(len(obs)), "seed": args.seed},
    )
    result = evaluate(haco_policy(state), make_env(EnvConfig(split="test")), args.eval_episodes)
    with open(os.path.join(args.out, "losses.json"), "w") as f:
        json.dump(history, f)
    with open(os.path.join(args.out, "eval.json"), "w") as f:
        json.dump({"history": [], "final": {k: v for k, v in result.items() if k != "wall_s"}}, f, indent=2)
    summary = {
        "run_dir": os.path.abspath(args.out),
        "interrupted": False,
        "method": "bc",
        "env_steps": int(len(obs)),  # training data usage: the demonstration transitions
        "takeover_steps": int(len(obs)),  # every demo step is a human (expert) action
        "total_safety_violations": None,  # offline: no training-time interaction
        "gradient_steps": int(config.steps),
        "final_loss": history[-1]["bc/loss"] if history else None,
        "test": {k: result[k] for k in TEST_KEYS},
        "wall_s": time.perf_counter() - start,
        "train_s": train_s,
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(json.dumps({k: v for k, v in summary.items() if k != "run_dir"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
