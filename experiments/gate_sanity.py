"""Sanity check of the simulated human's intervention policy (no learning).

Runs fixed agents through :class:`~haco_jax.human.SimulatedHuman` on a few train scenes and prints,
per agent, the takeover rate, takeover starts, intervention cost, crashes, road departures and
successes per episode. Expected with the default ``GateConfig``: a uniformly random agent is taken
over most of the time (> 60 % of steps) and the guarded car rarely crashes / leaves the road; an
agent that copies the expert sees ~0 % takeover.

Usage::

    PYTHONPATH=. .venv/bin/python experiments/gate_sanity.py --episodes 3 --max-steps 400
    PYTHONPATH=. .venv/bin/python experiments/gate_sanity.py --style rare-long --agents random
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _flag(info: dict, *names) -> bool:
    return any(bool(info.get(n, False)) for n in names)


def make_agent(name: str, rng: np.random.Generator, noise: float = 0.3):
    """Return ``(reset(env), act(env, obs) -> (2,) action)`` for a named fixed agent."""
    from haco_jax.human.expert import ExpertDriver

    if name == "random":
        return (lambda env: None), (lambda env, obs: rng.uniform(-1, 1, 2).astype(np.float32))
    if name in ("expert", "noisy-expert"):
        ex = ExpertDriver()
        std = 0.0 if name == "expert" else noise

        def act(env, obs):
            a = ex.act(env)
            if std:
                a = np.clip(a + rng.normal(0.0, std, 2), -1, 1)
            return np.asarray(a, np.float32)

        return ex.reset, act
    if name == "steer-right":
        return (lambda env: None), (lambda env, obs: np.array([0.3, 1.0], np.float32))
    raise ValueError(f"unknown agent {name!r}")


def run_agent(agent_name: str, args) -> dict:
    from haco_jax.envs import make_env
    from haco_jax.human import GateConfig, SimulatedHuman

    env = make_env(split="train")
    rng = np.random.default_rng(args.seed)
    gate = SimulatedHuman(GateConfig(style=args.style, seed=args.seed))
    agent_reset, agent_act = make_agent(agent_name, rng, args.noise)
    eps = []
    t0 = time.time()
    for ep in range(args.episodes):
        obs, info = env.reset(seed=args.scene_offset + ep)
        gate.reset(env)
        agent_reset(env)
        crashes = out_of_road = 0
        success = False
        steps = 0
        for t in range(args.max_steps):
            a_n = agent_act(env, obs)
            d = gate.step(obs, a_n, env)
            obs, r, term, trunc, info = env.step(d.human_action if d.takeover else a_n)
            steps += 1
            crashes += _flag(info, "crashed", "crash", "collision")
            out_of_road += _flag(info, "out_of_road", "off_road")
            success = success or _flag(info, "arrive_dest", "success", "arrived")
            if term or trunc:
                break
        eps.append(dict(steps=steps, takeover_rate=gate.episode_takeover_rate,
                        takeover_starts=gate.episode_takeover_starts, cost=gate.episode_cost,
                        crashes=crashes, out_of_road=out_of_road, success=success))
    env.close()
    wall = time.time() - t0
    total_steps = sum(e["steps"] for e in eps)
    return dict(
        agent=agent_name, style=args.style, episodes=len(eps), steps=total_steps,
        takeover_rate=gate.takeover_rate, takeover_starts=gate.total_takeover_starts,
        cost=gate.total_cost,
        crashes_per_ep=float(np.mean([e["crashes"] for e in eps])),
        out_of_road_per_ep=float(np.mean([e["out_of_road"] for e in eps])),
        success_rate=float(np.mean([e["success"] for e in eps])),
        triggers=dict(gate.trigger_counts), forecast_calls=gate.forecast_calls,
        steps_per_s=total_steps / max(wall, 1e-9), per_episode=eps,
    )


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", default="random,expert,noisy-expert",
                   help="comma list of: random, expert, noisy-expert, steer-right")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--style", default="frequent-short", choices=["frequent-short", "rare-long"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.3, help="action noise std of noisy-expert")
    p.add_argument("--scene-offset", type=int, default=0, help="first reset seed")
    p.add_argument("--json", default="", help="also write the results to this JSON file")
    args = p.parse_args(argv)

    results = [run_agent(a.strip(), args) for a in args.agents.split(",") if a.strip()]
    hdr = (f"{'agent':<13}{'style':<16}{'eps':>4}{'steps':>7}{'takeover':>10}{'starts':>8}"
           f"{'cost':>8}{'crash/ep':>9}{'offroad/ep':>11}{'success':>9}{'steps/s':>9}")
    print(hdr)
    for r in results:
        print(f"{r['agent']:<13}{r['style']:<16}{r['episodes']:>4}{r['steps']:>7}"
              f"{100 * r['takeover_rate']:>9.1f}%{r['takeover_starts']:>8}{r['cost']:>8.2f}"
              f"{r['crashes_per_ep']:>9.2f}{r['out_of_road_per_ep']:>11.2f}"
              f"{100 * r['success_rate']:>8.0f}%{r['steps_per_s']:>9.1f}")
    for r in results:
        print(r["agent"], "per episode:", [
            (e["steps"], round(e["takeover_rate"], 2), e["crashes"], e["out_of_road"], e["success"])
            for e in r["per_episode"]], "triggers:", r["triggers"])
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
