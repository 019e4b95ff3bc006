"""The imitation ceiling of an observation: DAgger with the expert labelling *every* visited state.

HACO learns from a copilot who demonstrates on takeover steps only. An upper bound on what any
learner that copies this copilot can reach from an observation is DAgger with the expert labelling
every state the learner visits: if that falls short, the gap is in the data (what the observation
shows), not in the method. This script measures it on HACO's actor.

Recipe (``docs/notes/observation-ceiling.md``, rebuilt as a tested script):

* Network: HACO's actor (256-256 tanh-Gaussian, ``BCConfig``'s defaults), trained by squared error
  of its mode ``tanh(mu)`` against the expert's action (``BCConfig.loss = "mse"``), Adam 3e-4,
  batch 256.
* Data: the train scenes, episode ``k`` on ``reset(seed=k)``, in rounds of ``--round-steps`` env
  steps (6,000). On every step :class:`~haco_jax.human.expert.ExpertDriver` labels the visited
  state; the executed action is the expert's with probability ``beta`` of the round, else the
  learner's deterministic action (round 0 is the expert alone). ``--betas`` 1, 0.5, 0.3, 0.1, then
  0 (8 rounds = 48K labels). Data is aggregated over rounds; after each round the actor trains
  ``--grad-steps`` (8,000) more steps, warm-started, and ``--final-grad-steps`` (20,000) more after
  the last.
* Evaluation after each round listed in ``--eval-rounds`` (default: all): the deterministic actor
  alone (no guardian) on ``--eval-episodes`` (50) test scenes, as ``haco eval --policy``.

Writes to ``--out`` (default ``results/obs-v2/dagger-ceiling/<observation>-s<seed>``):
``summary.json`` = ``{"observation", "seed", "env", "args", "rounds": [{"round", "beta",
"labels", "test_success", "test_safe_success", "test_cost", ...}, ...]}``, the final
``policy.msgpack`` (``haco eval --policy`` reads it) and ``curve.png`` (test success over labels).
A folder whose ``summary.json`` holds every round is skipped (``--force`` reruns it).

Usage (from the repository root)::

    SDL_VIDEODRIVER=offscreen JAX_PLATFORMS=cpu .venv/bin/python experiments/dagger_ceiling.py
    ... --env.observation v1 --seed 1             # today's 260-d observation, another seed
    ... --plot-only results/obs-v2/dagger-ceiling  # one figure of every run folder below
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root

import numpy as np

from experiments.common.dagger import collect_round, plot_curves, test_metrics, train_steps

DEFAULT_BETAS = "1.0,0.5,0.3,0.1,0,0,0,0"
ROOT = "results/obs-v2/dagger-ceiling"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", default=None, help=f"run folder (default {ROOT}/<observation>-s<seed>)")
    p.add_argument("--seed", type=int, default=0, help="learner init, batches and the beta mixture")
    p.add_argument("--round-steps", type=int, default=6000, help="env steps (labels) per round")
    p.add_argument("--betas", default=DEFAULT_BETAS, help="per-round probability of executing the expert's action")
    p.add_argument("--grad-steps", type=int, default=8000, help="gradient steps after each round")
    p.add_argument("--final-grad-steps", type=int, default=20000, help="extra gradient steps after the last")
    p.add_argument("--eval-episodes", type=int, default=50, help="test scenes per evaluation")
    p.add_argument("--eval-rounds", default="all", help="'all' or a comma list of rounds to evaluate after")
    p.add_argument("--expert-perception-m", type=float, default=None, help="the expert's range [m] (default: any)")
    p.add_argument("--force", action="store_true", help="rerun a finished folder")
    p.add_argument(
        "--plot-only", default=None, metavar="ROOT", help="only draw ROOT/curve.png from ROOT/*/summary.json"
    )
    from haco_jax.config.flags import add_config_flags
    from haco_jax.envs import EnvConfig

    add_config_flags(p, {"env": EnvConfig}, titles={"env": "env config (the train split is used for data)"})
    args = p.parse_args(argv)
    args.beta_list = [float(b) for b in args.betas.split(",") if b.strip()]
    if not args.beta_list or any(not 0.0 <= b <= 1.0 for b in args.beta_list):
        p.error(f"--betas: expected a comma list of numbers in [0, 1], got {args.betas!r}")
    for name in ("round_steps", "grad_steps", "eval_episodes"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}: expected >= 1, got {getattr(args, name)}")
    if args.final_grad_steps < 0:
        p.error(f"--final-grad-steps: expected >= 0, got {args.final_grad_steps}")
    n = len(args.beta_list)
    if args.eval_rounds == "all":
        args.eval_round_set = set(range(n))
    else:
        try:
            args.eval_round_set = {int(r) for r in args.eval_rounds.split(",") if r.strip()}
        except ValueError:
            p.error(f"--eval-rounds: expected 'all' or a comma list of ints, got {args.eval_rounds!r}")
        if not args.eval_round_set or not all(0 <= r < n for r in args.eval_round_set):
            p.error(f"--eval-rounds: rounds are 0..{n - 1}, got {args.eval_rounds!r}")
    return args


def run(args) -> dict:
    """The whole probe (module docstring); returns the summary it writes."""
    import jax

    from haco_jax.config import BCConfig
    from haco_jax.config.flags import config_from_flags
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.human.expert import ExpertDriver
    from haco_jax.learners import bc
    from haco_jax.runs.policy_file import save_policy
    from haco_jax.train_state import act

    env_config = config_from_flags(args, "env", EnvConfig, EnvConfig(split="train"))
    out = args.out or os.path.join(ROOT, f"{env_config.observation}-s{args.seed}")
    summary_path = os.path.join(out, "summary.json")
    if not args.force and os.path.exists(summary_path):
        with open(summary_path) as f:
            done = json.load(f)
        if done.get("finished"):
            print(f"skipped: {summary_path} holds a finished run (--force reruns it)", flush=True)
            return done
    os.makedirs(out, exist_ok=True)
    env = make_env(env_config.replace(split="train"))
    expert = ExpertDriver(perception_m=args.expert_perception_m)
    cfg = BCConfig(lr=3e-4, batch_size=256, loss="mse", update_block=1000)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    state = bc.create(cfg, obs_dim, act_dim, args.seed)
    rng = np.random.default_rng(args.seed)
    key = jax.random.PRNGKey(args.seed)

    def learner_act(obs):
        action, _ = act(state, obs, key, deterministic=True)
        return np.asarray(action)

    summary = {
        "observation": env_config.observation,
        "seed": args.seed,
        "obs_dim": int(obs_dim),
        "env": env_config.to_dict(),
        "args": {k: v for k, v in vars(args).items() if not k.startswith("env.") and k != "eval_round_set"},
        "command": "python experiments/dagger_ceiling.py " + " ".join(sys.argv[1:]),
        "finished": False,
        "rounds": [],
    }
    obs_all, labels_all = [], []
    episode, t0 = 0, time.time()
    last = len(args.beta_list) - 1
    for r, beta in enumerate(args.beta_list):
        obs, labels, records, episode = collect_round(
            env, expert, learner_act, 1.0 if r == 0 else beta, args.round_steps, rng, episode
        )
        obs_all.append(obs)
        labels_all.append(labels)
        steps = args.grad_steps + (args.final_grad_steps if r == last else 0)
        state, metrics = train_steps(state, np.concatenate(obs_all), np.concatenate(labels_all), steps)
        finished = [e for e in records if e["done"]]
        row = {
            "round": r,
            "beta": 1.0 if r == 0 else beta,
            "labels": int(sum(len(o) for o in obs_all)),
            "train_episodes": len(finished),
            "train_arrived": float(np.mean([e["arrived"] for e in finished])) if finished else None,
            "train_cost": float(np.mean([e["cost"] for e in finished])) if finished else None,
            "bc_mse": metrics.get("bc/mse"),
            "test_success": None,
            "test_safe_success": None,
            "test_cost": None,
        }
        if r in args.eval_round_set:
            row.update(test_metrics(state, env_config, args.eval_episodes))
        row["wall_s"] = round(time.time() - t0, 1)
        summary["rounds"].append(row)
        shown = ("round", "labels", "test_success", "test_safe_success", "test_cost", "wall_s")
        print(json.dumps({k: row[k] for k in shown}), flush=True)
        summary["finished"] = r == last
        with open(summary_path + ".tmp", "w") as f:
            json.dump(summary, f, indent=1)
        os.replace(summary_path + ".tmp", summary_path)
    env.close()
    save_policy(
        os.path.join(out, "policy.msgpack"),
        state,
        "bc",
        env_config,
        {"dagger_rounds": len(args.beta_list), "labels": summary["rounds"][-1]["labels"]},
    )
    plot_curves([summary_path], os.path.join(out, "curve.png"))
    return summary


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.plot_only:
        paths = glob.glob(os.path.join(args.plot_only, "*", "summary.json"))
        if not paths:
            print(f"error: no */summary.json under {args.plot_only}", file=sys.stderr)
            return 2
        print(plot_curves(paths, os.path.join(args.plot_only, "curve.png")))
        return 0
    from haco_jax.config.flags import CLIError

    try:
        run(args)
    except CLIError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
