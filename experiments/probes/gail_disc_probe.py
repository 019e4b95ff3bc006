"""Probe of GAIL's discriminator alone: at which Adam learning rate does it die on SafeDriving?

A GAIL run at the paper's discriminator learning rate (5e-3, one discriminator step per env
step) lost its discriminator after ~1K updates: ``D`` = 0.5 on every pair, BCE ``log 4``,
gradient penalty 1, so the generator's reward was 0 from then on
(``results/paper-protocol/gail-disc-lr-5e-3/``). This probe isolates the discriminator: it
trains :func:`haco_jax.learners.gail.discriminator_step` (the learner's own step, the default
``GAILConfig`` but for ``disc_lr``) on the expert demonstrations against a fixed agent data set,
``--agent-steps`` transitions of uniform random actions on the train scenes (what the replay
buffer holds at ``learning_starts``), batch ``GAILConfig.batch_size`` of each, for every
``--lrs`` value. Logged at ``--log-at`` updates: the BCE, the gradient penalty, mean ``D`` on
the batch's expert and agent pairs, and the share of the first tanh layer's units saturated
(``|tanh| > 0.99``) on 512 demo observations: the mechanism of the failure (a saturated unit
passes no gradient, so the penalty cannot revive it).

Writes ``--out``/probe.json (config, command line, one row per (lr, update)) and
``--out``/probe.png; prints a table. About 2 minutes for the three default rates here.

Usage::

    .venv/bin/python experiments/probes/gail_disc_probe.py                       # 5e-3, 1e-3, 3e-4
    .venv/bin/python experiments/probes/gail_disc_probe.py --lrs 5e-3 --updates 1000
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

import numpy as np

SATURATED = 0.99  # |tanh(pre-activation)| above this passes < 2% of the gradient


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lrs", default="5e-3,1e-3,3e-4", help="comma-separated discriminator learning rates")
    p.add_argument("--updates", type=int, default=3000, help="discriminator steps per learning rate")
    p.add_argument("--log-at", default="1,100,300,1000,2000,3000", help="updates at which a row is logged")
    p.add_argument("--agent-steps", type=int, default=10_000, help="random-action transitions of the agent set")
    p.add_argument("--demos", default="runs/demos/expert_36k.npz", help="expert demos (experiments/collect_demos.py)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/gail-disc-probe")
    args = p.parse_args(argv)
    try:
        args.lrs = [float(x) for x in args.lrs.split(",") if x.strip()]
        args.log_at = sorted({int(x) for x in args.log_at.split(",") if x.strip()})
    except ValueError as err:
        p.error(f"--lrs / --log-at: {err}")
    if not args.lrs or min(args.lrs) <= 0:
        p.error("--lrs: give one or more positive learning rates")
    if args.updates < 1 or args.agent_steps < 1:
        p.error("--updates and --agent-steps must be >= 1")
    if not os.path.isfile(args.demos):
        p.error(f"--demos {args.demos}: no such file (run experiments/collect_demos.py)")
    return args


def random_agent_pairs(steps: int, seed: int) -> dict:
    """``steps`` (obs, action) pairs of uniform random actions on the train scenes."""
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.training.loop_state import episode_seed

    rng = np.random.default_rng(seed)
    env = make_env(EnvConfig(split="train"))
    obs_rows, act_rows, episodes = [], [], 0
    obs, _ = env.reset(seed=episode_seed(seed, episodes))
    while len(obs_rows) < steps:
        action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        obs_rows.append(obs)
        act_rows.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episodes += 1
            obs, _ = env.reset(seed=episode_seed(seed, episodes))
    env.close()
    return {"obs": np.asarray(obs_rows, np.float32), "action": np.asarray(act_rows, np.float32)}


def saturated_share(params, obs: np.ndarray, act_dim: int) -> float:
    """Share of the first tanh layer's (unit, row) pairs with ``|tanh| > SATURATED`` on ``obs``
    rows with zero actions (the action columns of the kernel are the last ``act_dim``)."""
    layer = params["params"]["Dense_0"]
    pre = obs @ np.asarray(layer["kernel"])[:-act_dim] + np.asarray(layer["bias"])
    return float(np.mean(np.abs(np.tanh(pre)) > SATURATED))


def probe(lr: float, demos: dict, agent: dict, args) -> list[dict]:
    import jax

    from haco_jax.config import GAILConfig
    from haco_jax.learners import gail

    config = dataclasses.replace(GAILConfig(), disc_lr=lr)
    act_dim = agent["action"].shape[1]
    disc = gail.create(config, agent["obs"].shape[1], act_dim, args.seed).discriminator
    module = gail.discriminator_module(config)
    step = jax.jit(lambda d, e, a, m: gail.discriminator_step(d, module, e, a, m, config.grad_penalty))
    rng, b = np.random.default_rng(args.seed + 1), config.batch_size
    rows, probe_obs = [], demos["obs"][:512]
    for update in range(1, args.updates + 1):
        ie, ia = rng.integers(0, len(demos["obs"]), b), rng.integers(0, len(agent["obs"]), b)
        expert = {k: v[ie] for k, v in demos.items()}
        batch = {k: v[ia] for k, v in agent.items()}
        disc, m = step(disc, expert, batch, rng.uniform(size=(b, 1)).astype(np.float32))
        if update in args.log_at or update == args.updates:
            rows.append(
                {
                    "disc_lr": lr,
                    "update": update,
                    "bce": float(m["gail/disc_loss"]),
                    "grad_penalty": float(m["gail/grad_penalty"]),
                    "d_expert": float(m["gail/d_expert"]),
                    "d_agent": float(m["gail/d_agent"]),
                    "saturated_first_layer": saturated_share(disc.params, probe_obs, act_dim),
                }
            )
            r = rows[-1]
            print(
                f"{lr:8g} {update:7d} {r['bce']:7.4f} {r['grad_penalty']:7.4f} {r['d_expert']:6.3f} "
                f"{r['d_agent']:6.3f} {r['saturated_first_layer']:6.2f}",
                flush=True,
            )
    return rows


def plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for lr in sorted({r["disc_lr"] for r in rows}, reverse=True):
        sel = [r for r in rows if r["disc_lr"] == lr]
        x = [r["update"] for r in sel]
        axes[0].plot(x, [r["saturated_first_layer"] for r in sel], "o-", label=f"disc_lr {lr:g}")
        axes[1].plot(x, [r["grad_penalty"] for r in sel], "o-")
        axes[2].plot(x, [r["d_expert"] - r["d_agent"] for r in sel], "o-")
    for ax, title in zip(axes, ("first tanh layer: saturated share", "gradient penalty", "D(expert) - D(agent)")):
        ax.set_title(title)
        ax.set_xlabel("discriminator updates")
        ax.set_xscale("log")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from haco_jax.buffer import load_demos
    from haco_jax.learners import gail
    from haco_jax.runs.folder import write_json_atomic

    args = parse_args(argv)
    t0 = time.time()
    demos = gail.demo_pairs(load_demos(args.demos, flag="--demos"))
    agent = random_agent_pairs(args.agent_steps, args.seed)
    print(f"{'disc_lr':>8} {'update':>7} {'bce':>7} {'gp':>7} {'D_e':>6} {'D_a':>6} {'sat':>6}")
    rows = [row for lr in args.lrs for row in probe(lr, demos, agent, args)]
    os.makedirs(args.out, exist_ok=True)
    config = {k: v for k, v in vars(args).items()}
    write_json_atomic(
        os.path.join(args.out, "probe.json"),
        {"config": config, "argv": sys.argv[1:], "wall_s": time.time() - t0, "rows": rows},
    )
    plot(rows, os.path.join(args.out, "probe.png"))
    print(f"-> {os.path.join(args.out, 'probe.json')}, probe.png ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
