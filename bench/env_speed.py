"""Env throughput: SafeDriving (random and expert actions) next to raw highway-fast-v0.

    SDL_VIDEODRIVER=offscreen python bench/env_speed.py [--steps 3000]

All measured in the same process, single-threaded. highway-fast-v0 runs with the same policy /
simulation rates as SafeDriving (10 / 10 Hz), continuous actions and about the same vehicle count
(its default Kinematics observation); a second row shows it at its own 5 Hz / 5 Hz defaults.
Writes ``bench/results/env_speed.json`` and prints a table. Target: >= 150 steps/s for SafeDriving
with random actions, observation < 10% of a step.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

from haco_jax.envs import EnvConfig, make_env
from haco_jax.envs.forecast import forecast_unsafe
from haco_jax.human.expert import ExpertDriver


def _random_policy(rng):
    def act(env, obs):
        return rng.uniform(-1, 1, 2).astype(np.float32)

    return act


def run(env, policy, steps: int, seed: int = 0, timers=None) -> dict:
    obs, _ = env.reset(seed=seed)
    episodes, t_policy = 0, 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        tp = time.perf_counter()
        a = policy(env, obs)
        t_policy += time.perf_counter() - tp
        obs, r, te, tr, info = env.step(a)
        if te or tr:
            episodes += 1
            obs, _ = env.reset(seed=seed + episodes)
            if hasattr(policy, "reset"):
                policy.reset(env)
    wall = time.perf_counter() - t0
    env_time = wall - t_policy
    out = {
        "steps": steps,
        "episodes_finished": episodes,
        "wall_s": wall,
        "steps_per_s_env_only": steps / env_time,
        "steps_per_s_incl_policy": steps / wall,
        "policy_ms_per_step": 1e3 * t_policy / steps,
    }
    return out


class _ExpertPolicy:
    def __init__(self, env):
        self.ex = ExpertDriver()
        self.ex.reset(env)

    def reset(self, env):
        self.ex.reset(env)

    def __call__(self, env, obs):
        return self.ex.act(env)


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--out", default="bench/results/env_speed.json")
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    cfg = EnvConfig(split="train")
    rows = {}

    # SafeDriving, random actions, with observation timing
    env = make_env(cfg)
    u = env.unwrapped
    obs_t = [0.0, 0]
    orig = u._observe

    def timed_observe():
        t = time.perf_counter()
        o = orig()
        obs_t[0] += time.perf_counter() - t
        obs_t[1] += 1
        return o

    u._observe = timed_observe
    counts = []
    for s in cfg.seeds:
        env.reset(options={"scene_seed": s})
        counts.append(len(u.road.vehicles) - 1)
    mean_vehicles = float(np.mean(counts))
    r = run(env, _random_policy(rng), args.steps)
    r["obs_ms_per_call"] = 1e3 * obs_t[0] / obs_t[1]
    r["obs_fraction_of_step"] = (obs_t[0] / obs_t[1]) / (1.0 / r["steps_per_s_env_only"])
    rows["SafeDriving random"] = r
    u._observe = orig

    # SafeDriving, expert actions
    env = make_env(cfg)
    env.reset(seed=0)
    rows["SafeDriving expert"] = run(env, _ExpertPolicy(env), args.steps)

    # forecast cost
    env.reset(seed=0)
    ex = ExpertDriver()
    ex.reset(env)
    ts = []
    for i in range(300):
        a = rng.uniform(-1, 1, 2)
        t = time.perf_counter()
        forecast_unsafe(env, a, 10)
        ts.append(time.perf_counter() - t)
        _, _, te, tr, _ = env.step(ex.act(env))
        if te or tr:
            env.reset(seed=i)
            ex.reset(env)
    forecast_ms = 1e3 * float(np.median(ts))

    # raw highway-fast-v0, same rates, similar vehicle count, continuous actions
    nveh = max(int(round(mean_vehicles)), 1)
    hw_cfg = {
        "policy_frequency": 10,
        "simulation_frequency": 10,
        "vehicles_count": nveh,
        "action": {"type": "ContinuousAction"},
        "duration": 100,
    }
    henv = gym.make("highway-fast-v0", config=hw_cfg).unwrapped
    rows[f"highway-fast-v0 10/10 Hz, {nveh} vehicles, random"] = run(henv, _random_policy(rng), args.steps)
    hw5 = {
        "policy_frequency": 5,
        "simulation_frequency": 5,
        "vehicles_count": nveh,
        "action": {"type": "ContinuousAction"},
    }
    henv5 = gym.make("highway-fast-v0", config=hw5).unwrapped
    rows[f"highway-fast-v0 5/5 Hz, {nveh} vehicles, random"] = run(henv5, _random_policy(rng), args.steps)

    print("| env / policy | steps/s (env only) | steps/s (incl. policy) | episodes | notes |")
    print("|---|---|---|---|---|")
    for k, v in rows.items():
        note = ""
        if "obs_ms_per_call" in v:
            note = f"obs {v['obs_ms_per_call']:.3f} ms/step = {100 * v['obs_fraction_of_step']:.1f}% of a step"
        if k == "SafeDriving expert":
            note = f"expert {v['policy_ms_per_step']:.3f} ms/step"
        print(
            f"| {k} | {v['steps_per_s_env_only']:.0f} | {v['steps_per_s_incl_policy']:.0f} | "
            f"{v['episodes_finished']} | {note} |"
        )
    print(f"forecast_unsafe (10 steps): median {forecast_ms:.3f} ms/call")
    print(f"SafeDriving mean traffic vehicles per train scene: {mean_vehicles:.1f}")
    target = (
        rows["SafeDriving random"]["steps_per_s_env_only"] >= 150
        and rows["SafeDriving random"]["obs_fraction_of_step"] < 0.10
    )
    print(f"target (>=150 steps/s random, obs < 10% of a step): {'PASS' if target else 'FAIL'}")
    out = {
        "rows": rows,
        "forecast_ms_median": forecast_ms,
        "safedriving_mean_vehicles": mean_vehicles,
        "meets_target": bool(target),
        "env_config": cfg.to_dict(),
        "highway_fast_config": hw_cfg,
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0], "cpu_count": os.cpu_count()},
        "command": "python bench/env_speed.py " + " ".join(argv or sys.argv[1:]),
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
