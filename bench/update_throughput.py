"""HACO update throughput vs a plain two-critic SAC update on the same networks.

Measures, on random batches (obs dim 259, action dim 2, 256-256 MLPs by default):
  * compile time of the jitted update,
  * updates/s of one jitted ``update`` per call, and of ``update_many`` with K updates per call,
  * the same for the SAC reference (``haco_jax.baselines.sac``), in the same process,
and reports HACO / SAC ratios. Prints a table and writes ``bench/results/update_throughput.json``.

    python bench/update_throughput.py [--batch-sizes 1024 256] [--k 10] [--seconds 8]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from haco_jax import train_state as haco
from haco_jax.baselines import sac
from haco_jax.config import HACOConfig, SACConfig, to_dict


def random_batch(rng, batch_size, obs_dim, act_dim, leading=()):
    shape = tuple(leading) + (batch_size,)
    takeover = (rng.random(shape) < 0.5).astype(np.float32)
    agent = rng.uniform(-1, 1, shape + (act_dim,)).astype(np.float32)
    human = rng.uniform(-1, 1, shape + (act_dim,)).astype(np.float32)
    batch = {
        "obs": rng.normal(size=shape + (obs_dim,)).astype(np.float32),
        "next_obs": rng.normal(size=shape + (obs_dim,)).astype(np.float32),
        "agent_action": agent,
        "behavior_action": np.where(takeover[..., None] > 0, human, agent),
        "takeover": takeover,
        "intervention_cost": (rng.random(shape) * takeover).astype(np.float32),
        "terminated": (rng.random(shape) < 0.01).astype(np.float32),
        "truncated": np.zeros(shape, np.float32),
        "reward": rng.normal(size=shape).astype(np.float32),
        "env_cost": (rng.random(shape) < 0.05).astype(np.float32),
    }
    return {k: jnp.asarray(v) for k, v in batch.items()}


def measure(step_fn, state, batch, updates_per_call, seconds):
    """(compile_s, updates/s): first call timed as compile, then repeated calls for ``seconds``."""
    t0 = time.perf_counter()
    state, metrics = step_fn(state, batch)
    jax.block_until_ready(metrics)
    compile_s = time.perf_counter() - t0
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or calls < 3:
        state, metrics = step_fn(state, batch)
        calls += 1
    jax.block_until_ready(metrics)
    return compile_s, calls * updates_per_call / (time.perf_counter() - t0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1024, 256])
    parser.add_argument("--obs-dim", type=int, default=259)
    parser.add_argument("--act-dim", type=int, default=2)
    parser.add_argument("--k", type=int, default=10, help="updates per update_many call")
    parser.add_argument("--seconds", type=float, default=8.0, help="timing window per measurement")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "update_throughput.json"))
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    rows = []
    for batch_size in args.batch_sizes:
        haco_cfg = HACOConfig(batch_size=batch_size)
        sac_cfg = SACConfig(batch_size=batch_size)
        one = random_batch(rng, batch_size, args.obs_dim, args.act_dim)
        many = random_batch(rng, batch_size, args.obs_dim, args.act_dim, leading=(args.k,))
        for algo, module, cfg in (("HACO", haco, haco_cfg), ("SAC", sac, sac_cfg)):
            for mode, fn, batch, per_call in (
                ("update", module.update, one, 1),
                (f"update_many(K={args.k})", module.update_many, many, args.k),
            ):
                state = module.create(cfg, args.obs_dim, args.act_dim, seed=0)
                compile_s, ups = measure(fn, state, batch, per_call, args.seconds)
                rows.append({"algo": algo, "batch_size": batch_size, "mode": mode,
                             "updates_per_s": ups, "compile_s": compile_s})
                print(f"  measured {algo:4s} B={batch_size:5d} {mode:18s} {ups:7.2f} updates/s", flush=True)
    for row in rows:
        ref = next(r for r in rows if r["algo"] == "SAC" and r["batch_size"] == row["batch_size"] and r["mode"] == row["mode"])
        row["ratio_to_sac"] = row["updates_per_s"] / ref["updates_per_s"]

    header = f"{'algo':5s} {'batch':>6s} {'mode':19s} {'updates/s':>10s} {'vs SAC':>7s} {'compile s':>10s}"
    print("\n" + header + "\n" + "-" * len(header))
    for r in rows:
        print(f"{r['algo']:5s} {r['batch_size']:6d} {r['mode']:19s} {r['updates_per_s']:10.2f} {r['ratio_to_sac']:7.2f} {r['compile_s']:10.2f}")

    result = {
        "command": "python " + " ".join([os.path.relpath(__file__)] + (argv if argv is not None else sys.argv[1:])),
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                    "jax": jax.__version__, "backend": jax.default_backend()},
        "obs_dim": args.obs_dim, "act_dim": args.act_dim,
        "haco_config": to_dict(HACOConfig()), "rows": rows,
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
