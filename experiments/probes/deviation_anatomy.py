"""What a deviation takeover of the simulated human is made of (used by ``takeover_reasons.py``).

The behaviour judge's deviation rule fires when the RMS of the weighted control difference
``sqrt((accel_weight * d_accel)^2 + (steer_weight * d_steer)^2)`` between the agent and the
expert over the last ``judge_window_steps`` exceeds ``deviation_threshold``
(:mod:`haco_jax.human.behaviour`). :class:`DeviationWatch` follows an episode step by step and, at
each deviation start, records what the rule saw and what the car was doing:

* ``steer_share``: steering's share of the window's mean-square weighted deviation;
* ``expert_abs_steer`` / ``agent_abs_steer``: mean |steering command| over the window (normalised);
* ``expert_lane_change``: the expert was steering for a lane change on a step of the window or
  of the reaction delay before it (``ExpertDriver.changing_lane``);
* ``leader_gap_m``: bumper-to-bumper gap to the nearest vehicle or obstacle ahead in the ego's
  lane (inf if none), and ``leader_beyond_lidar``: that gap exceeds the lidar range, so nothing
  in the agent's observation shows it;
* ``lane_offset_fraction`` / ``heading_error_rad``: |offset from the lane centre| / lane width and
  |heading error| at the start.

:func:`summarise_starts` averages them over starts (shares and means; ``leader_beyond_lidar`` of
the starts with an expert lane change). Run as a script, it gives the reference: the same posture
measures for the expert driving alone, on its lane-keeping steps::

    .venv/bin/python experiments/probes/deviation_anatomy.py --episodes 10 --out results/paper-protocol/takeover-reasons
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

import numpy as np

KEYS = ("steer_share", "expert_abs_steer", "agent_abs_steer", "lane_offset_fraction", "heading_error_rad")


class DeviationWatch:
    """Per-episode record of the last steps' controls; :meth:`on_start` describes a deviation start.

    ``window``: the judge window (steps); ``lookback``: steps in which an expert lane change counts
    (the window plus the reaction delay); ``steer_weight`` / ``accel_weight``: the judge's weights.
    """

    def __init__(self, window: int, lookback: int, steer_weight: float, accel_weight: float, lidar_range: float):
        self.weights, self.lidar_range = np.array([accel_weight, steer_weight]), lidar_range
        self._controls = collections.deque(maxlen=window)  # (agent (2,), expert (2,))
        self._changing = collections.deque(maxlen=lookback)

    def observe(self, agent_action, expert_action, expert_changing_lane: bool) -> None:
        """One step: the agent's proposal, the expert's action (both (2,) [accel, steer])."""
        self._controls.append((np.asarray(agent_action, np.float64), np.asarray(expert_action, np.float64)))
        self._changing.append(bool(expert_changing_lane))

    def on_start(self, env) -> dict:
        """The record of a deviation start (see the module docstring) on ``env``'s current state."""
        agent, expert = (np.array(x) for x in zip(*self._controls))
        sq = (self.weights * (agent - expert)) ** 2  # (T, 2): accel, steer
        u = env.unwrapped
        ego, rs = u.vehicle, u.road_state()
        front, _ = u.road.neighbour_vehicles(ego, ego.lane_index)
        gap = math.inf if front is None else float(ego.bumper_gap(front))
        return {
            "steer_share": float(sq[:, 1].sum() / max(sq.sum(), 1e-12)),
            "expert_abs_steer": float(np.abs(expert[:, 1]).mean()),
            "agent_abs_steer": float(np.abs(agent[:, 1]).mean()),
            "expert_lane_change": any(self._changing),
            "leader_gap_m": gap,
            "leader_beyond_lidar": gap > self.lidar_range,
            "lane_offset_fraction": float(abs(rs["lane_offset"]) / rs["lane_width"]),
            "heading_error_rad": float(abs(rs["heading_error"])),
        }


def summarise_starts(starts: list[dict]) -> dict:
    """Means of :data:`KEYS`, the share of starts with an expert lane change, and of those the
    share whose leader is beyond the lidar range; ``{"n": 0}`` for no starts."""
    if not starts:
        return {"n": 0}
    changes = [s for s in starts if s["expert_lane_change"]]
    out = {"n": len(starts), **{k: float(np.mean([s[k] for s in starts])) for k in KEYS}}
    out["expert_lane_change_share"] = len(changes) / len(starts)
    out["unseen_leader_share_of_lane_changes"] = (
        float(np.mean([s["leader_beyond_lidar"] for s in changes])) if changes else None
    )
    return out


def expert_posture(env, episodes: int) -> dict:
    """The expert alone on scenes ``0..episodes-1`` of ``env``: over its steps while not changing
    lanes, the mean and 90th percentile of |lane offset| / lane width, |heading error| [rad] and
    |steering command| (normalised)."""
    from haco_jax.human.expert import ExpertDriver

    expert, rows = ExpertDriver(), []
    for k in range(episodes):
        env.reset(seed=k)
        expert.reset(env)
        terminated = truncated = False
        while not (terminated or truncated):
            action = expert.act(env)
            if not expert.changing_lane:
                rs = env.unwrapped.road_state()
                rows.append((abs(rs["lane_offset"]) / rs["lane_width"], abs(rs["heading_error"]), abs(action[1])))
            _, _, terminated, truncated, _ = env.step(action)
    x = np.array(rows)
    names = ("lane_offset_fraction", "heading_error_rad", "abs_steer")
    out = {"steps": len(rows)}
    for i, name in enumerate(names):
        out[name] = {"mean": float(x[:, i].mean()), "p90": float(np.quantile(x[:, i], 0.9))}
    return out


def main(argv=None) -> int:
    from haco_jax.envs import EnvConfig, make_env

    p = argparse.ArgumentParser(description="the expert's own lane-keeping posture (a deviation start's reference)")
    p.add_argument("--split", choices=("train", "test"), default="train")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", default="results/paper-protocol/takeover-reasons")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    env = make_env(EnvConfig(split=args.split))
    try:
        result = expert_posture(env, args.episodes)
    finally:
        env.close()
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "expert_posture.json")
    with open(path, "w") as f:
        json.dump({"command": " ".join(["python", *sys.argv]), "config": vars(args), **result}, f, indent=1)
    print(json.dumps(result, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
