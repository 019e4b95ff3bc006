"""Collect expert demonstrations for BC: the rule-based expert drives train scenes alone.

    SDL_VIDEODRIVER=offscreen python experiments/collect_demos.py [--steps 36000] [--seed 0] \
        [--out runs/demos/expert_36k_v2.npz]

Episodes are reset with the training loop's ``episode_seed(seed, k)`` (train split). Every row
is a ReplayBuffer transition with ``behavior_action = human_action = agent_action = expert
action`` and ``takeover = 1``; collection stops after exactly ``--steps`` transitions (the last
episode may be cut). Prints success rate and mean episode cost of the (complete) collection
episodes and writes ``<out>`` plus ``<out>.json`` (collection statistics).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root

import numpy as np

from haco_jax.buffer import ReplayBuffer
from haco_jax.envs import EnvConfig, make_env
from haco_jax.human.expert import ExpertDriver
from haco_jax.training.loop_state import episode_seed

DEFAULT_OUT = "runs/demos/expert_36k_v2.npz"  # observation v2 (the v1 demos: expert_36k.npz)


def collect(steps: int, seed: int = 0, env_config: EnvConfig | None = None, progress: bool = True):
    """Returns ``(buffer, stats)`` with ``steps`` expert transitions from train scenes."""
    env = make_env(env_config or EnvConfig(split="train"))
    expert = ExpertDriver()
    obs_dim, act_dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    buffer = ReplayBuffer(steps, obs_dim, act_dim)
    episodes: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc="demos", unit="step", dynamic_ncols=True)
    start = time.perf_counter()
    while buffer.total_added < steps:
        obs, _ = env.reset(seed=episode_seed(seed, len(episodes)))
        expert.reset(env)
        ret = cost = 0.0
        length = 0
        done = False
        info: dict = {}
        while not done and buffer.total_added < steps:
            action = np.asarray(expert.act(env), np.float32)
            next_obs, reward, terminated, truncated, info = env.step(action)
            c = float(info.get("cost", 0.0))
            buffer.add(
                obs=obs,
                agent_action=action,
                behavior_action=action,
                human_action=action,
                takeover=1.0,
                intervention_cost=0.0,
                next_obs=next_obs,
                terminated=float(terminated),
                truncated=float(truncated),
                reward=float(reward),
                env_cost=c,
            )
            ret += float(reward)
            cost += c
            length += 1
            obs = next_obs
            done = terminated or truncated
            if bar is not None:
                bar.update(1)
        episodes.append(
            {
                "complete": bool(done),
                "success": bool(info.get("arrived", False)),
                "cost": cost,
                "return": ret,
                "length": length,
            }
        )
    if bar is not None:
        bar.close()
    env.close()
    complete = [e for e in episodes if e["complete"]] or episodes
    stats = {
        "steps": int(buffer.total_added),
        "episodes": len(episodes),
        "complete_episodes": len(complete),
        "success_rate": float(np.mean([e["success"] for e in complete])),
        "mean_cost": float(np.mean([e["cost"] for e in complete])),
        "mean_return": float(np.mean([e["return"] for e in complete])),
        "total_cost": float(sum(e["cost"] for e in episodes)),
        "seed": seed,
        "wall_s": time.perf_counter() - start,
    }
    return buffer, stats


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=36_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error("--steps must be >= 1")
    buffer, stats = collect(args.steps, args.seed, progress=not args.no_progress)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    buffer.save(args.out)
    with open(args.out + ".json", "w") as f:
        json.dump(stats, f, indent=2)
    print(
        f"collected {stats['steps']} transitions in {stats['episodes']} episodes: "
        f"success {stats['success_rate']:.2f}, mean episode cost {stats['mean_cost']:.3f}, "
        f"mean return {stats['mean_return']:.1f} -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
