"""Sanity check of the simulated human's intervention policy (no learning): properties P1-P7.

Fixed agents drive train and test scenes through the simulated human, for each judge
(``person``, the default; ``behaviour``, the copilot of the v1 results; ``proposal``, the first
simulated human) and each style:

* ``expert``: the expert's own action (expect ~0 takeover);
* ``expert-noise`` (P1, noise floor): the expert's action with HACO's exploration noise,
  ``tanh(atanh(a_e) + N(0, diag([0.10, 0.22]^2)))`` -> takeover on <= 10% of steps;
* ``stop`` / ``crawl`` (P2, no free stand-still): the expert's steering, but braking to a stop and
  holding it, or holding 20% of the expert's target speed -> taken over within 30 steps (3 s) of
  falling below 30% of the expert's target speed where the expert would drive on, every episode;
* ``random`` (P3): uniform random actions -> taken over on >= 70% of steps with <= 1 safety
  violation (env cost) per 1,000 guarded steps;
* ``lane-keeper`` (P6): the expert, but it keeps its lane where the expert would change (MOBIL's
  gain threshold raised from 0.15 to 2 m/s^2: it leaves a lane only when it is blocked) -> taken
  over on <= 5% of steps (a person does not take over a car that keeps another safe lane);
* ``static-blind`` (P7): the expert, blind to static objects and keeping its lane (it drives
  into the cones and broken-down cars in its lane) -> the median lead time of the takeovers
  before the would-be contact with a static object (bumper gap / speed at the takeover start,
  for starts with one in the car's path within 100 m) is >= 2 s. It keeps its lane because an
  agent that swerves into a blocked lane a second before the object leaves no copilot two
  seconds: that measures the agent's lateness, not the copilot's.

Also reported: takeover starts per 100 steps and mean takeover length (P5: rare-long has fewer,
longer takeovers than frequent-short), and the measured reaction delay of the takeover starts
(P4: 0.2-0.3 s except reflexes to imminent danger). Writes ``--json`` (default
``results/gate_sanity.json``) with every row, the checks and the command line.

The verdicts against the bars: :mod:`experiments.probes.gate_checks`.

Usage::

    .venv/bin/python experiments/probes/gate_sanity.py                # all, ~5 min
    .venv/bin/python experiments/probes/gate_sanity.py --judges behaviour --styles rare-long \\
        --agents random --episodes 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

import numpy as np

from experiments.probes.gate_checks import checks

AGENTS = ("expert", "expert-noise", "stop", "crawl", "random", "lane-keeper", "static-blind")
#: HACO's exploration noise (pre-tanh std of [accel, steer]) measured in the training runs.
EXPLORATION_STD = np.array([0.10, 0.22])
SLOW_FRACTION = 0.3  # P2: "below 30% of the expert's speed"
P6_LANE_CHANGE_GAIN = 2.0  # [m/s^2] the lane-keeper's MOBIL gain threshold (the expert's: 0.15)
P7_RANGE_M = 100.0  # a takeover start counts for P7 when a static object is in the path this close


def make_agent(name: str, rng: np.random.Generator, target_speed: float, perception_m=None):
    """Return ``(reset(env), act(env) -> (2,) action)`` for a named fixed agent (the expert-based
    ones drive with the judge's expert, ``perception_m`` its range)."""
    from haco_jax.human.expert import ExpertDriver

    if name == "random":
        return (lambda env: None), (lambda env: rng.uniform(-1, 1, 2).astype(np.float32))
    if name not in AGENTS:
        raise ValueError(f"unknown agent {name!r}: expected one of {AGENTS}")
    ex = ExpertDriver(
        target_speed=target_speed,
        perception_m=perception_m,
        lane_change_min_gain={"lane-keeper": P6_LANE_CHANGE_GAIN, "static-blind": 1e9}.get(name),
        sees_static=name != "static-blind",
    )

    def act(env):
        a = np.asarray(ex.act(env), np.float64)
        speed = env.unwrapped.vehicle.speed
        if name == "expert-noise":
            pre = np.arctanh(np.clip(a, -0.999, 0.999)) + rng.normal(0.0, EXPLORATION_STD)
            a = np.tanh(pre)
        elif name == "stop":
            a[0] = -0.5 if speed > 0.2 else 0.0
        elif name == "crawl":
            a[0] = np.clip(0.5 * (0.2 * target_speed - speed), -1.0, 1.0)
        return a.astype(np.float32)

    return ex.reset, act


def case_gate_config(judge: str, style: str, args):
    """The case's ``GateConfig``: ``judge``, ``style``, ``args.seed`` and the ``--gate.<field>``
    overrides given on the command line (other fields); ``CLIError`` for a bad value."""
    from haco_jax.config.flags import config_from_flags
    from haco_jax.human import GateConfig

    return config_from_flags(args, "gate", GateConfig, GateConfig(judge=judge, style=style, seed=args.seed))


def static_lead_s(env) -> float | None:
    """Seconds before the ego would reach the nearest static object in its path at its speed
    (bumper gap / speed), if one is within :data:`P7_RANGE_M` and the ego moves, else None."""
    from highway_env.vehicle.objects import Obstacle

    from haco_jax.human.person import path_hazard

    gap, obj = path_hazard(env, lead_s=10.0)
    speed = float(env.unwrapped.vehicle.speed)
    if obj is None or not isinstance(obj, Obstacle) or gap > P7_RANGE_M or speed < 0.5:
        return None
    return max(gap, 0.0) / speed


def run_case(judge: str, style: str, split: str, agent: str, args) -> dict:
    from haco_jax.envs import make_env
    from haco_jax.human import make_gate
    from haco_jax.human.behaviour import SLOW_GO_ACCEL

    env = make_env(split=split)
    target = float(env.unwrapped.env_config.ego_target_speed)
    rng = np.random.default_rng(args.seed)
    gate_config = case_gate_config(judge, style, args)
    gate = make_gate(gate_config)
    agent_reset, agent_act = make_agent(agent, rng, target, gate_config.expert_perception_m)
    eps, delays, reflexes, lengths, static_leads = [], [], 0, [], []
    t0 = time.time()
    for ep in range(args.episodes):
        env.reset(seed=args.scene_offset + ep)
        gate.reset(env)
        agent_reset(env)
        cost = 0.0
        slow_since, p2_latency = None, None
        trigger_step = None
        info = {}
        for t in range(args.max_steps):
            a_n = agent_act(env)
            d = gate.step(None, a_n, env)
            reason = d.info.get("reason", "")
            if d.takeover_start:
                delays.append(0 if trigger_step is None else t - trigger_step)
                reflexes += int(":urgent" in reason)
                trigger_step = None
            elif d.info.get("pending", -1) >= 0 and trigger_step is None:
                trigger_step = t
            if d.takeover_start:
                lengths.append(0)
                lead = static_lead_s(env)
                if lead is not None:
                    static_leads.append(lead)
            if d.takeover:
                lengths[-1] += 1
            speed = env.unwrapped.vehicle.speed
            expert_go = d.info["expert_action"][0] > SLOW_GO_ACCEL
            if slow_since is None and speed < SLOW_FRACTION * target and expert_go:
                slow_since = t
            if slow_since is not None and p2_latency is None and d.takeover:
                p2_latency = t - slow_since
            _, _, term, trunc, info = env.step(d.human_action if d.takeover else a_n)
            cost += float(info.get("cost", 0.0))
            if term or trunc:
                break
        eps.append(
            dict(
                steps=gate.episode_steps,
                takeover_rate=gate.episode_takeover_rate,
                takeover_starts=gate.episode_takeover_starts,
                cost=cost,
                arrived=bool(info.get("arrived", False)),
                slow_at=slow_since,
                p2_latency=p2_latency,
            )
        )
    env.close()
    steps = sum(e["steps"] for e in eps)
    starts = gate.total_takeover_starts
    return dict(
        judge=judge,
        style=style,
        split=split,
        agent=agent,
        episodes=len(eps),
        steps=steps,
        takeover_rate=gate.takeover_rate,
        starts_per_100=100.0 * starts / max(steps, 1),
        mean_takeover_length=float(np.mean(lengths)) if lengths else 0.0,
        violations_per_1000=1000.0 * sum(e["cost"] for e in eps) / max(steps, 1),
        arrival_rate=float(np.mean([e["arrived"] for e in eps])),
        mean_reaction_delay_steps=float(np.mean(delays)) if delays else float("nan"),
        delayed_start_range=[int(min((x for x in delays if x), default=0)), int(max(delays, default=0))],
        reflex_share=reflexes / max(starts, 1),
        triggers=dict(gate.trigger_counts),
        static_leads_s=static_leads,
        steps_per_s=steps / max(time.time() - t0, 1e-9),
        per_episode=eps,
    )


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", default=",".join(AGENTS), help=f"comma list of {AGENTS}")
    p.add_argument("--judges", default="person,behaviour,proposal")
    p.add_argument("--styles", default="frequent-short,rare-long")
    p.add_argument("--splits", default="train,test")
    p.add_argument("--episodes", type=int, default=4, help="scenes per case (reset seeds 0..N-1)")
    p.add_argument("--max-steps", type=int, default=600)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene-offset", type=int, default=0, help="first reset seed")
    p.add_argument("--json", default="results/gate_sanity.json")
    from haco_jax.config.flags import add_config_flags
    from haco_jax.human import GateConfig

    add_config_flags(p, {"gate": GateConfig}, show_defaults=False, titles={"gate": "GateConfig overrides"})
    args = p.parse_args(argv)
    for field in ("judge", "style", "seed"):
        if getattr(args, f"gate.{field}") is not None:
            p.error(f"--gate.{field}: use --judges / --styles / --seed")

    split_list = lambda s: [x.strip() for x in s.split(",") if x.strip()]  # noqa: E731
    from haco_jax.config.flags import CLIError

    try:  # a bad --gate.<field> value stops here, before any case runs
        for judge in split_list(args.judges):
            for style in split_list(args.styles):
                case_gate_config(judge, style, args)
    except CLIError as err:
        p.error(str(err))
    rows = []
    hdr = (
        f"{'judge':<10}{'style':<15}{'split':<6}{'agent':<13}{'steps':>6}{'takeover':>9}"
        f"{'starts/100':>11}{'len':>6}{'viol/1k':>8}{'arrive':>7}{'delay':>6}{'reflex':>7}"
    )
    print(hdr, flush=True)
    for judge in split_list(args.judges):
        for style in split_list(args.styles):
            for split in split_list(args.splits):
                for agent in split_list(args.agents):
                    r = run_case(judge, style, split, agent, args)
                    rows.append(r)
                    print(
                        f"{judge:<10}{style:<15}{split:<6}{agent:<13}{r['steps']:>6}"
                        f"{100 * r['takeover_rate']:>8.1f}%{r['starts_per_100']:>11.2f}"
                        f"{r['mean_takeover_length']:>6.1f}{r['violations_per_1000']:>8.2f}"
                        f"{r['arrival_rate']:>7.2f}{r['mean_reaction_delay_steps']:>6.2f}"
                        f"{r['reflex_share']:>7.2f}",
                        flush=True,
                    )
    write_report(rows, args)


def write_report(rows: list[dict], args) -> None:
    """Print the verdicts of ``rows`` (``gate_checks.checks``) and write them with the rows to ``args.json``."""
    verdicts = checks(rows)
    for c in verdicts:
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in c.items()})
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(
                dict(
                    command="python " + " ".join(sys.argv),
                    args={k: v for k, v in vars(args).items() if v is not None or not k.startswith("gate.")},
                    checks=verdicts,
                    rows=rows,
                ),
                f,
                indent=2,
                default=float,
            )


if __name__ == "__main__":
    main()
