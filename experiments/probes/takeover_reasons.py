"""Why does the copilot still take over? Committed policies driven with the simulated human.

HACO's takeover rate levels off near 30% of the steps (5-6 starts per 100 steps) from about 5K
steps on and does not fall further (``metrics.csv``). This script asks the simulated human why:
each committed policy (``<run>/policy.msgpack``) drives with the default simulated human as its
copilot, exactly as in training (sampled actions unless ``--deterministic``; the human's action is
executed while it holds the wheel), and every takeover start is tallied by the trigger that
started it (:class:`~haco_jax.human.behaviour.BehaviourHuman`):

* ``danger:collision`` / ``danger:out_of_road``: the car's motion is forecast into danger the
  expert would avoid (``:urgent`` starts, reflexes without the reaction delay, are counted too);
* ``heading`` / ``lane``: the car points away from the road or straddles a lane line;
* ``slow``: too slow where the expert would drive on;
* ``deviation``: erratic or wrong controls (RMS deviation from the expert over the judge window);
* ``hazard`` / ``stuck`` (the person judge only, :class:`~haco_jax.human.person.PersonHuman`): a
  stopped object ahead that the car is not handling, seconds before; the car standing against one.

Each deviation start is also taken apart (:mod:`deviation_anatomy`): steering's share of the
deviation, whether the expert was changing lanes, and whether the thing ahead it may have changed
lanes for was beyond the lidar range (invisible to the agent), the car's lane offset and heading.

The same judge sees every policy, whatever copilot it was trained with (``--gate.<field>``
flags change it, e.g. ``--gate.style rare-long``). Also reported per policy: the takeover share of
the steps, starts per 100 steps, mean takeover length, arrivals and cost with the copilot.

Writes ``--out``/takeover_reasons.json (the config, the command line, per policy the totals and
one row per episode) and prints a table. About 2-5 minutes per policy here.

Usage::

    .venv/bin/python experiments/probes/takeover_reasons.py results/paper-protocol/main/runs/haco-s*/policy.msgpack
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

import numpy as np

from experiments.common.tables import write_probe_report
from experiments.probes.deviation_anatomy import DeviationWatch, summarise_starts

REASONS = ("danger:collision", "danger:out_of_road", "heading", "lane", "slow", "deviation", "hazard", "stuck")


def parse_args(argv=None):
    from haco_jax.config.flags import CLIError, add_config_flags, config_from_flags
    from haco_jax.human import GateConfig

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policies", nargs="+", help="policy files (<run>/policy.msgpack)")
    p.add_argument("--split", choices=("train", "test"), default="train", help="scene set (episode k: scene k)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per policy")
    p.add_argument("--deterministic", action="store_true", help="the policy's mode instead of sampled actions")
    p.add_argument("--seed", type=int, default=0, help="seed of the action samples and of the simulated human")
    p.add_argument("--out", default="results/paper-protocol/takeover-reasons")
    add_config_flags(p, {"gate": GateConfig}, show_defaults=False, titles={"gate": "the simulated human (GateConfig)"})
    args = p.parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        p.error("--episodes must be >= 1 and --seed >= 0")
    missing = [f for f in args.policies if not os.path.isfile(f)]
    if missing:
        p.error(f"no such policy file: {missing[0]}")
    try:
        args.gate = config_from_flags(args, "gate", GateConfig, GateConfig(seed=args.seed))
    except CLIError as err:  # a bad --gate.<field> value
        p.error(str(err))
    if args.gate.kind != "simulated":
        p.error("--gate.kind must be 'simulated': the script asks the simulated human why it takes over")
    return args


def start_reason(reason: str) -> tuple[str, bool]:
    """``"start:danger:collision:urgent"`` -> ``("danger:collision", True)``: the trigger of a
    takeover start (``info["reason"]`` of the gate) and whether it was a reflex."""
    if not reason.startswith("start:"):
        raise ValueError(f"not a takeover start: {reason!r}")
    body = reason[len("start:") :]
    urgent = body.endswith(":urgent")
    return (body[: -len(":urgent")] if urgent else body), urgent


def deviation_watch(gate, env) -> DeviationWatch:
    """A :class:`DeviationWatch` with the judge's window, reaction delay and weights."""
    cfg = gate.config
    lookback = cfg.judge_window_steps + cfg.reaction_delay_steps + cfg.reaction_delay_jitter_steps + 1
    return DeviationWatch(
        cfg.judge_window_steps, lookback, cfg.steer_weight, cfg.accel_weight, env.unwrapped.env_config.lidar_range
    )


def drive(policy_fn, env, gate, seed: int) -> dict:
    """One episode of ``policy_fn`` with ``gate`` as copilot; its takeover starts by trigger, and
    what each deviation start was made of (``deviation_starts``, see :mod:`deviation_anatomy`)."""
    obs, info = env.reset(seed=seed)
    gate.reset(env)
    watch = deviation_watch(gate, env)
    starts, reflexes, steps, takeover_steps, cost = collections.Counter(), 0, 0, 0, 0.0
    speeds_at_start, deviation_starts = [], []
    terminated = truncated = False
    while not (terminated or truncated):
        agent_action = policy_fn(obs)
        decision = gate.step(obs, agent_action, env)
        watch.observe(agent_action, decision.info["expert_action"], gate.expert.changing_lane)
        if decision.takeover_start:
            why, urgent = start_reason(decision.info.get("reason", ""))
            starts[why] += 1
            reflexes += int(urgent)
            speeds_at_start.append(float(env.unwrapped.vehicle.speed))
            if why == "deviation":
                deviation_starts.append(watch.on_start(env))
        takeover_steps += int(decision.takeover)
        obs, _, terminated, truncated, info = env.step(decision.human_action if decision.takeover else agent_action)
        cost += float(info.get("cost", 0.0))
        steps += 1
    return {
        "scene_seed": int(info["scene_seed"]),
        "steps": steps,
        "takeover_steps": takeover_steps,
        "starts": dict(starts),
        "reflexes": reflexes,
        "mean_speed_at_start": float(np.mean(speeds_at_start)) if speeds_at_start else None,
        "arrived": bool(info["arrived"]),
        "cost": cost,
        "deviation_starts": deviation_starts,
    }


def summarise(rows: list[dict]) -> dict:
    """Totals over episodes: takeover share, starts per 100 steps and their split by trigger."""
    steps = sum(r["steps"] for r in rows)
    held = sum(r["takeover_steps"] for r in rows)
    starts = collections.Counter()
    for r in rows:
        starts.update(r["starts"])
    n_starts = sum(starts.values())
    return {
        "steps": steps,
        "takeover_rate": held / max(steps, 1),
        "starts_per_100": 100.0 * n_starts / max(steps, 1),
        "mean_takeover_length": held / max(n_starts, 1),
        "starts": {k: starts.get(k, 0) for k in sorted(set(REASONS) | set(starts))},
        "start_share": {k: starts.get(k, 0) / max(n_starts, 1) for k in sorted(set(REASONS) | set(starts))},
        "reflex_share": sum(r["reflexes"] for r in rows) / max(n_starts, 1),
        "arrival_rate": float(np.mean([r["arrived"] for r in rows])),
        "mean_cost": float(np.mean([r["cost"] for r in rows])),
        "deviation_anatomy": summarise_starts([d for r in rows for d in r.get("deviation_starts", [])]),
    }


def analyse(path: str, args) -> dict:
    from haco_jax.config.env import EnvConfig
    from haco_jax.envs import make_env
    from haco_jax.evaluation.rollout import haco_policy
    from haco_jax.human import make_gate
    from haco_jax.runs.policy_file import load_policy, stored_env_config

    policy = load_policy(path)
    env = make_env((stored_env_config(policy) or EnvConfig()).replace(split=args.split))
    gate = make_gate(args.gate)
    policy_fn = haco_policy(policy, deterministic=args.deterministic, seed=args.seed)
    try:
        rows = [drive(policy_fn, env, gate, k) for k in range(args.episodes)]
    finally:
        env.close()
    totals = summarise(rows)
    for r in rows:  # per episode, the summary of its deviation starts (the report stays small)
        r["deviation_anatomy"] = summarise_starts(r.pop("deviation_starts"))
    return {"policy": os.path.relpath(path), "method": policy.meta.get("method"), **totals, "episodes": rows}


def anatomy_cells(result: dict) -> list[str]:
    """The table's deviation-anatomy cells of one policy ("-" where there were no such starts)."""
    a = result["deviation_anatomy"]
    if not a["n"]:
        return ["-"] * 4
    unseen = a["unseen_leader_share_of_lane_changes"]
    return [
        f"{a['steer_share']:.0%}",
        f"{a['expert_lane_change_share']:.0%}",
        "-" if unseen is None else f"{unseen:.0%}",
        f"{a['lane_offset_fraction']:.2f}",
    ]


def main(argv=None) -> int:
    args = parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    results = []
    for path in args.policies:
        results.append(analyse(path, args))
        r = results[-1]
        print(f"{r['policy']}: takeover {r['takeover_rate']:.1%}, starts {r['starts']}", flush=True)
    header = ["policy", "takeover share", "starts / 100 steps", "mean length", *REASONS, "reflexes", "arrived"]
    header += ["deviation: steer share", "expert lane change", "of those, leader unseen", "|offset| / lane"]
    rows = []
    for r in results:
        cells = [r["policy"], f"{r['takeover_rate']:.1%}", f"{r['starts_per_100']:.1f}"]
        cells += [f"{r['mean_takeover_length']:.1f}", *(f"{r['start_share'].get(k, 0.0):.0%}" for k in REASONS)]
        rows.append(cells + [f"{r['reflex_share']:.0%}", f"{r['arrival_rate']:.2f}", *anatomy_cells(r)])
    config = {k: v for k, v in vars(args).items() if k not in ("policies", "gate") and not k.startswith("gate.")}
    config["gate"] = dataclasses.asdict(args.gate)
    write_probe_report(os.path.join(args.out, "takeover_reasons.json"), header, rows, config, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
