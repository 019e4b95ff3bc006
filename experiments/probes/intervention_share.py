"""How much HACO's intervention Q moves its actor, next to the proxy Q: the question behind
ablation (c) (no intervention Q) and (b) (a constant intervention cost).

    python experiments/probes/intervention_share.py RUN_DIR [RUN_DIR ...] [--step 30000] \\
        [--rows 2048] [--candidates 64] [--json OUT]

HACO's actor maximises ``J(s, a) = min_i Q_i(s, a) - agg_i Qc_i(s, a) - alpha * log pi(a|s)``
(``agg``: ``HACOConfig.q_int_aggregation``). Only how each critic varies with ``a`` reaches the
actor. From a run's checkpoint at ``--step`` (train state and replay buffer), over ``--rows``
buffer states drawn uniformly (seed 0), each with ``--candidates`` actions drawn uniformly on
``[-1, 1]^A`` and the actor's mode ``tanh(mu(s))``:

* ``q_spread`` / ``q_int_spread``: the mean over states of the std over the candidates of the
  proxy Q / of Q_int (critic units); ``spread_ratio``: the second over the first;
* ``choice_changed``: the share of states where the best candidate by ``Q - Qc`` is not the best
  by ``Q`` alone (how often Q_int changes which action the critics prefer);
* ``grad_ratio``: the median over states of ``|dQc/da| / |dQ/da|`` at the actor's mode;
* ``grad_agree``: the share of states where ``-dQc/da`` and ``dQ/da`` point the same way
  (cosine > 0): Q_int pushes the actor where the proxy Q already does.

A run without an intervention Q (``--haco.use_intervention_q false``) has nothing to measure and
is reported as such.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root


def share_numbers(q: np.ndarray, qc: np.ndarray, grad_q: np.ndarray, grad_qc: np.ndarray) -> dict:
    """The module docstring's numbers from critic values and action gradients.

    ``q``, ``qc``: ``(R, K)`` proxy Q (twin min) and Q_int (aggregated) at ``K`` candidate actions
    of ``R`` states; ``grad_q``, ``grad_qc``: ``(R, A)`` their gradients in the action at the
    actor's mode.
    """
    q, qc = np.asarray(q, np.float64), np.asarray(qc, np.float64)
    grad_q, grad_qc = np.asarray(grad_q, np.float64), np.asarray(grad_qc, np.float64)
    q_spread, qc_spread = float(np.mean(q.std(axis=1))), float(np.mean(qc.std(axis=1)))
    norm_q, norm_qc = np.linalg.norm(grad_q, axis=1), np.linalg.norm(grad_qc, axis=1)
    cosine = np.sum(-grad_qc * grad_q, axis=1) / np.maximum(norm_q * norm_qc, 1e-12)
    return {
        "rows": int(q.shape[0]),
        "actions_per_state": int(q.shape[1]),
        "q_spread": q_spread,
        "q_int_spread": qc_spread,
        "spread_ratio": qc_spread / max(q_spread, 1e-12),
        "choice_changed": float(np.mean(np.argmax(q - qc, axis=1) != np.argmax(q, axis=1))),
        "grad_ratio": float(np.median(norm_qc / np.maximum(norm_q, 1e-12))),
        "grad_agree": float(np.mean(cosine > 0)),
    }


def measure(state, obs: np.ndarray, candidates: int, seed: int = 0) -> dict:
    """:func:`share_numbers` of a HACO train state at the states ``obs`` ``(R, O)``: ``candidates``
    uniform actions per state (``seed``) and the actor's mode, which is also where the gradients
    are taken."""
    import jax
    import jax.numpy as jnp

    from haco_jax.losses import aggregate_members
    from haco_jax.train_state import act, networks

    critic = networks(state.config, state.act_dim)[1]
    how = state.config.q_int_aggregation
    rows, act_dim = obs.shape[0], state.act_dim
    mode = np.asarray(act(state, obs, jax.random.PRNGKey(0), deterministic=True)[0])
    uniform = np.random.default_rng(seed).uniform(-1.0, 1.0, (rows, candidates, act_dim)).astype(np.float32)
    actions = np.concatenate([mode[:, None], uniform], axis=1)  # (R, K + 1, A)

    def q_of(params, o, a, combine):
        return combine(critic.apply(params, o, a).astype(jnp.float32))

    proxy = lambda q: jnp.min(q, axis=0)  # noqa: E731
    intervention = lambda q: aggregate_members(q, how)  # noqa: E731
    tiled = np.repeat(obs, candidates + 1, axis=0)
    flat = actions.reshape(-1, act_dim)
    q = np.asarray(q_of(state.proxy_q.params, tiled, flat, proxy)).reshape(rows, -1)
    qc = np.asarray(q_of(state.int_q.params, tiled, flat, intervention)).reshape(rows, -1)

    def grad_of(params, combine):
        return np.asarray(jax.grad(lambda a: jnp.sum(q_of(params, obs, a, combine)))(jnp.asarray(mode)))

    return share_numbers(q, qc, grad_of(state.proxy_q.params, proxy), grad_of(state.int_q.params, intervention))


def share_of(run_dir: str, step: int, rows: int, candidates: int) -> dict:
    """:func:`measure` on ``rows`` states of a finished run's buffer at checkpoint ``step``."""
    from experiments.common.run_state import state_and_buffer
    from haco_jax.runs.restore import load_run_config

    config = load_run_config(run_dir)
    out = {"run": os.path.basename(os.path.normpath(run_dir)), "step": step}
    if config.method != "haco":
        raise SystemExit(f"{run_dir}: a {config.method} run; this probe reads HACO runs")
    if not config.haco.use_intervention_q:
        return {**out, "use_intervention_q": False}
    _, state, buffer = state_and_buffer(run_dir, step)
    idx = np.sort(np.random.default_rng(0).choice(len(buffer), size=min(rows, len(buffer)), replace=False))
    obs = buffer.gather(idx, ("obs",))["obs"]
    return {**out, "use_intervention_q": True, "cost_fn": config.haco.cost_fn, **measure(state, obs, candidates)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--step", type=int, default=30_000, help="the checkpoint to read (env steps)")
    p.add_argument("--rows", type=int, default=2048, help="buffer states, drawn uniformly (seed 0)")
    p.add_argument("--candidates", type=int, default=64, help="uniform candidate actions per state")
    p.add_argument("--json", default="")
    args = p.parse_args(argv)
    if args.rows < 1 or args.candidates < 1:
        raise SystemExit("--rows and --candidates must be >= 1")
    missing = [r for r in args.runs if not os.path.isdir(os.path.join(r, "checkpoints"))]
    if missing:
        raise SystemExit(f"no checkpoints/ in {', '.join(missing)} (the probe reads a checkpoint's state and buffer)")
    results = []
    for run_dir in args.runs:
        results.append(share_of(run_dir, args.step, args.rows, args.candidates))
        print(json.dumps(results[-1]))
    if args.json:
        with open(args.json, "w") as f:
            header = {"step": args.step, "rows": args.rows, "candidates": args.candidates}
            json.dump({**header, "runs": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
