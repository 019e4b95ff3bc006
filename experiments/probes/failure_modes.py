"""How do a policy's test episodes end? Each one classified from what the car did at the end.

Drives each committed policy (``<run>/policy.msgpack``) alone on the 50 test scenes, as ``haco
eval --policy`` does (deterministic; ``--stochastic`` samples), and records per step the speed,
contact and the two commands. Every episode gets one class:

* ``arrived``: reached the end of the route (also after collisions, as in the tables);
* ``off-road``: left the road (the episode ends there);
* a time-out at the horizon, by the last ``--window`` steps (10 s at 10 Hz):
  ``stopped, braking`` (mean speed < ``--stop-speed`` m/s, mean acceleration command < -0.1: the
  car holds itself still), ``stopped, pinned`` (stopped, accelerating, touching an object on at
  least half of the steps: the push-back of what it drives into holds it), ``stopped, idle``
  (stopped otherwise) or ``slow`` (still moving, too slowly to arrive).

For the time-outs it also reports when the car came to its final stop and its mean |steering|
command from then on (a car at rest cannot turn, whatever it steers). With ``--expert-probe N``
each stopped episode is driven again, as before, to 100 steps after its final stop, and the
expert (the simulated human's driver) then drives for ``N`` steps: does the copilot itself get
the car out of that spot (``expert_progress_m``, metres along the route)?

Writes ``--out``/failure_modes.json (the config, the command line, per policy the class counts and
one row per episode) and prints a table. About 1.5 minutes per policy here.

Usage::

    .venv/bin/python experiments/probes/failure_modes.py results/paper-protocol/main/runs/haco-s*/policy.msgpack
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

import numpy as np

from experiments.common.tables import write_probe_report

STOPPED = ("stopped, braking", "stopped, pinned", "stopped, idle")  # time-outs at rest
CLASSES = ("arrived", "off-road", *STOPPED, "slow")
BRAKING = -0.1  # mean acceleration command below this: braking
PINNED_CONTACT = 0.5  # share of the window's steps in contact
FREED_M = 10.0  # [m] the expert drove the car at least this far from a stop: it got out


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policies", nargs="+", help="policy files (<run>/policy.msgpack)")
    p.add_argument("--episodes", type=int, default=50, help="test episodes per policy (episode k: test scene k)")
    p.add_argument("--window", type=int, default=100, help="the last steps of a time-out that classify it")
    p.add_argument("--stop-speed", type=float, default=0.5, help="m/s: below it, on average, the car is stopped")
    p.add_argument("--stochastic", action="store_true", help="sample the actions (haco eval --stochastic)")
    p.add_argument("--eval-seed", type=int, default=0, help="the sampling key's seed (--stochastic)")
    p.add_argument("--expert-probe", type=int, default=0, metavar="N",
                   help="let the expert drive N steps from each final stop (0: off)")  # fmt: skip
    p.add_argument("--out", default="results/paper-protocol/failure-modes")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.window < 1 or args.stop_speed <= 0 or args.expert_probe < 0:
        p.error("--episodes and --window must be >= 1, --stop-speed > 0, --expert-probe >= 0")
    if args.expert_probe and args.stochastic:
        p.error("--expert-probe replays each episode: it needs the deterministic policy (no --stochastic)")
    missing = [f for f in args.policies if not os.path.isfile(f)]
    if missing:
        p.error(f"no such policy file: {missing[0]}")
    return args


def classify(speed: np.ndarray, accel: np.ndarray, contact: np.ndarray, arrived: bool, off_road: bool,
             window: int, stop_speed: float) -> str:  # fmt: skip
    """The class of one episode from its per-step ``speed`` (m/s), acceleration command in [-1, 1]
    and contact flags (each ``(T,)``), and how it ended."""
    if arrived:
        return "arrived"
    if off_road:
        return "off-road"
    last = slice(max(0, len(speed) - window), None)
    if speed[last].mean() >= stop_speed:
        return "slow"
    if accel[last].mean() < BRAKING:
        return "stopped, braking"
    if contact[last].mean() >= PINNED_CONTACT:
        return "stopped, pinned"
    return "stopped, idle"


def drive(policy_fn, env, seed: int, window: int, stop_speed: float) -> dict:
    """One test episode; its class and what the car did from its final stop on."""
    obs, info = env.reset(seed=seed)
    speed, accel, steer, contact = [], [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        action = policy_fn(obs)
        obs, _, terminated, truncated, info = env.step(action)
        speed.append(float(info["speed"]))
        accel.append(float(action[0]))
        steer.append(float(action[1]))
        contact.append(bool(info["in_contact"]))
    speed, accel, steer, contact = map(np.asarray, (speed, accel, steer, contact))
    kind = classify(speed, accel, contact, bool(info["arrived"]), bool(info["out_of_road"]), window, stop_speed)
    row = {
        "scene_seed": int(info["scene_seed"]),
        "class": kind,
        "length": len(speed),
        "collisions": int(info["collisions"]),
        "route_completion": float(info["route_completion"]),
        "final_stop_step": None,
        "held_accel": None,
        "held_abs_steer": None,
    }
    if kind in STOPPED:
        moving = np.flatnonzero(speed >= stop_speed)
        stop_step = int(moving[-1] + 1) if len(moving) else 0
        held = slice(min(stop_step, len(speed) - 1), None)
        row.update(final_stop_step=stop_step, held_accel=float(accel[held].mean()),
                   held_abs_steer=float(np.abs(steer[held]).mean()))  # fmt: skip
    return row


def expert_progress(policy_fn, env, seed: int, handover_step: int, steps: int) -> float:
    """Metres along the route that the expert drives in ``steps`` steps from where the policy is
    at ``handover_step`` of episode ``seed`` (the deterministic policy drives again up to there)."""
    from haco_jax.human.expert import ExpertDriver

    obs, _ = env.reset(seed=seed)
    for _ in range(handover_step):
        obs, _, terminated, truncated, _ = env.step(policy_fn(obs))
        if terminated or truncated:
            return 0.0
    expert, progress = ExpertDriver(), 0.0
    expert.reset(env)
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(expert.act(env))
        progress += float(info["progress"])
        if terminated or truncated:
            break
    return progress


def analyse(path: str, args) -> dict:
    from haco_jax.config.env import EnvConfig
    from haco_jax.envs import make_env
    from haco_jax.evaluation.rollout import haco_policy
    from haco_jax.runs.policy_file import load_policy, stored_env_config

    policy = load_policy(path)
    env = make_env((stored_env_config(policy) or EnvConfig()).replace(split="test"))
    policy_fn = haco_policy(policy, deterministic=not args.stochastic, seed=args.eval_seed)
    try:
        rows = [drive(policy_fn, env, k, args.window, args.stop_speed) for k in range(args.episodes)]
        for k, row in enumerate(rows):
            if args.expert_probe and row["class"] in STOPPED:
                handover = min(row["final_stop_step"] + 100, row["length"] - 1)
                row["expert_progress_m"] = expert_progress(policy_fn, env, k, handover, args.expert_probe)
    finally:
        env.close()
    counts = collections.Counter(r["class"] for r in rows)
    stopped = [r for r in rows if r["class"] in STOPPED]
    return {
        "policy": os.path.relpath(path),
        "method": policy.meta.get("method"),
        "counts": {c: counts.get(c, 0) for c in CLASSES},
        "stopped_median_stop_step": float(np.median([r["final_stop_step"] for r in stopped])) if stopped else None,
        "stopped_mean_abs_steer": float(np.mean([r["held_abs_steer"] for r in stopped])) if stopped else None,
        "stopped_expert_freed": (
            sum(r.get("expert_progress_m", 0.0) > FREED_M for r in stopped) if args.expert_probe else None
        ),
        "episodes": rows,
    }


def main(argv=None) -> int:
    args = parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    results = []
    for path in args.policies:
        results.append(analyse(path, args))
        print(f"{results[-1]['policy']}: {results[-1]['counts']}", flush=True)
    header = [
        "policy",
        *CLASSES,
        "median final stop (step)",
        "mean |steer| while stopped",
        f"expert gets out (> {FREED_M:.0f} m)",
    ]
    rows = []
    for r in results:
        stop, steer = r["stopped_median_stop_step"], r["stopped_mean_abs_steer"]
        cells = [r["policy"], *(str(r["counts"][c]) for c in CLASSES)]
        cells += ["-" if stop is None else f"{stop:.0f}", "-" if steer is None else f"{steer:.2f}"]
        freed = r["stopped_expert_freed"]
        cells.append("-" if freed is None else f"{freed} of {sum(r['counts'][c] for c in STOPPED)}")
        rows.append(cells)
    config = {k: v for k, v in vars(args).items() if k != "policies"}
    write_probe_report(os.path.join(args.out, "failure_modes.json"), header, rows, config, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
