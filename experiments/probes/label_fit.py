"""How well a finished run's final actor reproduces the copilot's takeover labels it trained on,
and (HACO) whether its proxy Q ranks the copilot's action above the actor's own.

    python experiments/probes/label_fit.py RUN_DIR [RUN_DIR ...] [--step 30000] [--json OUT]

From the run's checkpoint at ``--step`` (train state and replay buffer), over the buffer's
takeover rows (``takeover == 1``: ``human_action`` is the label):

* ``label_mse``: mean over rows of ``|tanh(mu(s)) - a_h|^2`` (both action dimensions), the
  squared error HG-DAgger's ``mse`` loss minimises; ``steer_abs`` / ``accel_abs``: the mean
  absolute error of each dimension;
* ``label_mse_last10k``: the same over the takeover rows of the last 10K env steps;
* (HACO, PVP: learners with a ``proxy_q`` critic) ``q_prefers_label``: the share of takeover rows
  where the twin-min proxy Q of ``(s, a_h)`` exceeds that of ``(s, tanh(mu(s)))``, and the mean
  gap ``q_gap`` (label minus actor) of the two.

It asks whether a learner that has the labels copies them, and whether a critic that ranks them
hands that ranking to its actor.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root


def fit_of(run_dir: str, step: int) -> dict:
    """The numbers of the module docstring for one run folder."""
    import jax
    import jax.numpy as jnp

    from experiments.common.run_state import state_and_buffer
    from haco_jax.train_state import act, networks

    config, state, buffer = state_and_buffer(run_dir, step)
    rows = buffer.gather(np.arange(len(buffer)))
    take = rows["takeover"] > 0.5
    obs, label = rows["obs"][take], rows["human_action"][take]
    mode = np.asarray(act(state, obs, jax.random.PRNGKey(0), deterministic=True)[0])
    err = mode - label
    late = np.arange(len(buffer))[take] >= len(buffer) - 10_000
    out = {
        "run": os.path.basename(os.path.normpath(run_dir)),
        "method": config.method,
        "step": step,
        "takeover_rows": int(take.sum()),
        "label_mse": float(np.mean(np.sum(err**2, -1))),
        "label_mse_last10k": float(np.mean(np.sum(err[late] ** 2, -1))),
        "steer_abs": float(np.mean(np.abs(err[:, 0]))),
        "accel_abs": float(np.mean(np.abs(err[:, 1]))),
    }
    if hasattr(state, "proxy_q"):
        critic = networks(state.config, state.act_dim)[1]
        params = state.proxy_q.params

        def q(a):
            return np.asarray(jnp.min(critic.apply(params, jnp.asarray(obs), jnp.asarray(a)), axis=0))

        gap = q(label) - q(mode)
        out.update(q_prefers_label=float(np.mean(gap > 0)), q_gap=float(np.mean(gap)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--step", type=int, default=30_000, help="the checkpoint to read (env steps)")
    p.add_argument("--json", default="")
    args = p.parse_args(argv)
    results = []
    for run_dir in args.runs:
        r = fit_of(run_dir, args.step)
        results.append(r)
        print(json.dumps(r))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"step": args.step, "runs": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
