"""Probe: can the expert get a car out of a stop against an obstacle? (vehicle v2 vs v1)

On each of the first 40 train scenes that hold a static obstacle, a test agent blind to static
objects steers for the first obstacle's lane and drives into it; from the first contact on the
expert drives. Counts the scenes where the car then gets 6 m past the obstacle and arrives.

    SDL_VIDEODRIVER=offscreen .venv/bin/python experiments/probes/expert_backout.py --vehicle v2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

import numpy as np


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", default="v2", choices=("v1", "v2"))
    p.add_argument("--scenes", type=int, default=40, help="reset seeds 0..N-1 of the train split")
    args = p.parse_args(argv)
    from highway_env.vehicle.objects import Obstacle

    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.human.expert import ExpertDriver

    env = make_env(EnvConfig(split="train", vehicle=args.vehicle))
    hit = freed = arrived = 0
    for seed in range(args.scenes):
        env.reset(seed=seed)
        u = env.unwrapped
        obstacles = [o for o in u.road.objects if isinstance(o, Obstacle)]
        if not obstacles:
            continue
        first = min(obstacles, key=lambda o: o.route_s)
        lane = u.route.lane_id_at(first.route_d)
        expert, blind = ExpertDriver(), ExpertDriver(sees_static=False)
        expert.reset(env)
        blind.reset(env)
        contact, passed, info = False, False, {}
        for _ in range(900):
            a = expert.act(env)
            if not contact:
                a = blind.act(env)
                target = u.route.lane_index(u.vehicle.route_block, lane)
                a[1] = np.clip(blind._ctrl.steering_control(target) / u.env_config.max_steer, -1.0, 1.0)
            *_, terminated, truncated, info = env.step(a)
            contact = contact or bool(info["crashed"])
            passed = passed or (contact and u.vehicle.route_s > first.route_s + 6.0)
            if terminated or truncated:
                break
        hit += contact
        freed += passed
        arrived += contact and bool(info.get("arrived"))
    out = {"vehicle": args.vehicle, "scenes_with_contact": hit, "got_past": freed, "arrived": arrived}
    print(out)
    return out


if __name__ == "__main__":
    main()
