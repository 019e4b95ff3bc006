"""The rounds of ``experiments/dagger_ceiling.py`` (the imitation ceiling of an observation):
collecting a round with the expert labelling every visited state (:func:`collect_round`), the BC
steps on the aggregated labels (:func:`train_steps`), the test of the actor alone
(:func:`test_metrics`) and the curve of test success over labels (:func:`plot_curves`)."""

from __future__ import annotations

import json
import os

import numpy as np


def collect_round(env, expert, learner_act, beta: float, steps: int, rng: np.random.Generator, episode: int):
    """Drive ``steps`` env steps on train scenes from reset seed ``episode`` on, executing the
    expert's action with probability ``beta`` (else ``learner_act(obs)``); the expert labels every
    visited state. Returns ``(obs (steps, D) float32, labels (steps, 2) float32, episode records,
    next reset seed)``; an episode cut by the end of the round is recorded with ``done=False``."""
    obs_rows, labels, records = [], [], []
    done_steps = 0
    while done_steps < steps:
        obs, info = env.reset(seed=episode)
        expert.reset(env)
        episode += 1
        done, n, n_expert, cost = False, 0, 0, 0.0
        while not done and done_steps < steps:
            a_expert = np.asarray(expert.act(env), np.float32)
            obs_rows.append(np.asarray(obs, np.float32))
            labels.append(a_expert)
            if beta >= 1.0 or rng.random() < beta:
                action, n_expert = a_expert, n_expert + 1
            else:
                action = learner_act(obs)
            obs, _, terminated, truncated, info = env.step(action)
            cost += float(info.get("cost", 0.0))
            done = terminated or truncated
            done_steps, n = done_steps + 1, n + 1
        records.append(
            {
                "scene_seed": int(info.get("scene_seed", -1)),
                "done": bool(done),
                "arrived": bool(info.get("arrived", False)),
                "cost": cost,
                "length": n,
                "expert_share": n_expert / max(n, 1),
            }
        )
    return np.stack(obs_rows), np.stack(labels), records, episode


def train_steps(state, obs: np.ndarray, labels: np.ndarray, steps: int):
    """``steps`` BC gradient steps on the aggregated data (:func:`haco_jax.learners.bc.fit`, in
    blocks of the state's ``update_block``); returns ``(state, last block's metrics)``."""
    from haco_jax.learners import bc

    return bc.fit(state, obs, labels, steps)


def test_metrics(state, env_config, episodes: int) -> dict:
    """The deterministic actor alone on ``episodes`` test scenes (``haco eval --policy``'s protocol)."""
    from haco_jax.envs import make_env
    from haco_jax.evaluation.rollout import evaluate, haco_policy

    env = make_env(env_config.replace(split="test", scene_seeds=None))
    result = evaluate(haco_policy(state), env, episodes)
    env.close()
    keys = (
        "success_rate",
        "safe_success_rate",
        "mean_cost",
        "crash_rate",
        "out_of_road_rate",
        "pinned_rate",
        "mean_speed",
    )
    out = {f"test_{k}": float(result[k]) for k in keys}
    out["test_success"] = out.pop("test_success_rate")
    out["test_safe_success"] = out.pop("test_safe_success_rate")
    out["test_cost"] = out.pop("test_mean_cost")
    return out


def plot_curves(paths, out_png: str) -> str:
    """Test success over labels, one line per ``summary.json`` in ``paths``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for path in sorted(paths):
        with open(path) as f:
            s = json.load(f)
        pts = [(r["labels"], r["test_success"]) for r in s["rounds"] if r.get("test_success") is not None]
        if pts:
            x, y = zip(*pts)
            ax.plot(np.array(x) / 1000, y, marker="o", label=os.path.basename(os.path.dirname(path)))
    ax.set_xlabel("expert labels (thousands)")
    ax.set_ylabel("test success (50 scenes, no guardian)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("DAgger ceiling: the expert labels every visited state")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
