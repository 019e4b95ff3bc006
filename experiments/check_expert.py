"""Measure the rule-based ExpertDriver on the SafeDriving test scenes (issue 3 acceptance bar:
>= 95% success, <= 0.2 mean episode cost; the paper's human expert: 98% / 0.16).

    SDL_VIDEODRIVER=offscreen python experiments/check_expert.py [--split test] [--scenes 50]

Prints a table (one row per scene + summary) and writes ``results/expert.json``.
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


def run_episode(env, expert, scene_seed: int) -> dict:
    obs, info = env.reset(options={"scene_seed": scene_seed})
    expert.reset(env)
    ret, cost, n, speeds = 0.0, 0.0, 0, []
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(expert.act(env))
        ret += r
        cost += info["cost"]
        n += 1
        speeds.append(info["speed"])
        done = term or trunc
    success = bool(info["arrived"])
    return {
        "scene_seed": scene_seed,
        "success": success,
        "safe_success": success and cost == 0.0,
        "cost": cost,
        "crashed": info["collisions"] > 0,
        "collisions": int(info["collisions"]),
        "out_of_road": bool(info["out_of_road"]),
        "route_completion": info["route_completion"],
        "return": ret,
        "length": n,
        "mean_speed": float(np.mean(speeds)),
        "route_length": float(env.unwrapped.route.length),
        "lanes": int(env.unwrapped.route.num_lanes),
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--split", default="test", choices=["train", "test"])
    p.add_argument("--scenes", type=int, default=50)
    p.add_argument("--target-speed", type=float, default=16.0)
    p.add_argument("--perception-m", type=float, default=None, help="the expert's range [m] (default: unlimited)")
    p.add_argument("--out", default="results/expert.json")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.human.expert import ExpertDriver

    cfg = EnvConfig(split=args.split, num_scenes_per_split=max(args.scenes, 1))
    env = make_env(cfg)
    try:
        expert = ExpertDriver(target_speed=args.target_speed, perception_m=args.perception_m)
    except ValueError as err:
        p.error(str(err))
    rows = []
    t0 = time.time()
    steps = 0
    for seed in cfg.seeds[: args.scenes]:
        row = run_episode(env, expert, seed)
        steps += row["length"]
        rows.append(row)
        if not args.quiet:
            flag = "OK " if row["success"] else "OFFRD" if row["out_of_road"] else "TIMEOUT"
            flag += "+COL" if row["crashed"] else ""  # collided on the way (episodes go on)
            print(
                f"scene {seed:>7d} lanes {row['lanes']} len {row['route_length']:6.0f}m  "
                f"{flag:11s} cost {row['cost']:.0f} compl {row['route_completion']:.2f} "
                f"speed {row['mean_speed']:5.1f} steps {row['length']:4d}",
                flush=True,
            )
    wall = time.time() - t0
    summary = {
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "safe_success_rate": float(np.mean([r["safe_success"] for r in rows])),
        "mean_episode_cost": float(np.mean([r["cost"] for r in rows])),
        "collisions_per_episode": float(np.mean([r["collisions"] for r in rows])),
        "crash_rate": float(np.mean([r["crashed"] for r in rows])),
        "out_of_road_rate": float(np.mean([r["out_of_road"] for r in rows])),
        "route_completion": float(np.mean([r["route_completion"] for r in rows])),
        "mean_speed_mps": float(np.mean([r["mean_speed"] for r in rows])),
        "mean_episode_length": float(np.mean([r["length"] for r in rows])),
        "mean_return": float(np.mean([r["return"] for r in rows])),
        "episodes": len(rows),
        "steps_per_s": steps / wall,
        "wall_s": wall,
    }
    print()
    print("| split | episodes | success | mean cost | route completion | mean speed (m/s) | episode length |")
    print("|---|---|---|---|---|---|---|")
    print(
        f"| {args.split} | {summary['episodes']} | {summary['success_rate']:.2%} | "
        f"{summary['mean_episode_cost']:.3f} | {summary['route_completion']:.3f} | "
        f"{summary['mean_speed_mps']:.2f} | {summary['mean_episode_length']:.1f} |"
    )
    bar = summary["success_rate"] >= 0.95 and summary["mean_episode_cost"] <= 0.2
    print(f"acceptance (>=95% success, <=0.2 cost): {'PASS' if bar else 'FAIL'}")
    out = {
        "summary": summary,
        "meets_bar": bool(bar),
        "episodes": rows,
        "env_config": cfg.to_dict(),
        "expert": {"target_speed": args.target_speed, "perception_m": args.perception_m},
        "command": " ".join(
            [os.path.basename(sys.executable), "experiments/check_expert.py"]
            + (argv if argv is not None else sys.argv[1:])
        ),
    }
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    return out


def run_expert(out_dir: str, episodes: int = 50) -> dict:
    """The rule-based expert on test scenes (the same seeds ``evaluate`` uses); writes
    ``<out_dir>/summary.json``."""
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.evaluation.rollout import TEST_KEYS, evaluate
    from haco_jax.human.expert import ExpertDriver

    env = make_env(EnvConfig(split="test"))
    expert = ExpertDriver()
    start = time.perf_counter()
    result = evaluate(lambda obs: expert.act(env), env, episodes, on_reset=expert.reset)
    env.close()
    summary = {
        "method": "expert",
        "interrupted": False,
        "env_steps": None,
        "takeover_steps": None,
        "total_safety_violations": None,
        "test": {k: result[k] for k in TEST_KEYS},
        "episodes": episodes,
        "wall_s": time.perf_counter() - start,
    }
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    return summary


if __name__ == "__main__":
    main()
