"""HACO update throughput vs a plain two-critic SAC update on the same networks.

Measures, on random batches (obs dim 259, action dim 2, 256-256 MLPs by default):
  * compile time of the jitted update,
  * updates/s of one jitted ``update`` per call, and of ``update_many`` with K updates per call,
  * the same for the SAC reference (``haco_jax.baselines.sac``), in the same process,
  * the unfused HACO update (the four separate losses differentiated together) as a reference
    for the fused objective,
and reports ratios to SAC. Prints a table and writes ``bench/results/update_throughput.json``.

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


def separate_losses_step(state, batch):
    """HACO update that differentiates the four separate pure losses (each critic call scores
    its own actions, so the state projection of ``s`` is computed per loss): the unfused
    reference for :func:`haco_jax.losses.haco_objective`."""
    from haco_jax import losses
    from haco_jax.train_state import _apply_adam, networks, optimizers
    import optax

    config = state.config
    actor, critic, _ = networks(config, state.act_dim)
    actor_opt, critic_opt, alpha_opt = optimizers(config)
    rng, k_next, k_now = jax.random.split(state.rng, 3)
    shape = (batch["obs"].shape[0], state.act_dim)
    noise_next, noise_now = jax.random.normal(k_next, shape), jax.random.normal(k_now, shape)
    alpha = jnp.exp(state.temperature.params["params"]["log_alpha"])
    na, nl = losses.policy_action(actor, state.actor.params, batch["next_obs"], noise_next)
    na, nl = losses.sg(na), losses.sg(nl)

    def total(p):
        lq, _ = losses.proxy_q_loss(p["proxy_q"], state.proxy_q_target, critic, batch, na, nl, alpha, config.gamma, config.cql_weight)
        lc, _ = losses.intervention_q_loss(p["int_q"], state.int_q_target, critic, batch, na, config.gamma, "min")
        lp, m = losses.policy_loss(p["actor"], p["proxy_q"], p["int_q"], actor, critic, batch["obs"], noise_now, alpha, "min")
        la, _ = losses.temperature_loss(p["temperature"], m["policy/log_prob"], config.resolved_target_entropy(state.act_dim))
        return lq + lc + lp + la, m

    params = {"actor": state.actor.params, "proxy_q": state.proxy_q.params,
              "int_q": state.int_q.params, "temperature": state.temperature.params}
    (_, metrics), g = jax.value_and_grad(total, has_aux=True)(params)
    q, qc = _apply_adam(critic_opt, state.proxy_q, g["proxy_q"]), _apply_adam(critic_opt, state.int_q, g["int_q"])
    return state.replace(
        step=state.step + 1, rng=rng, actor=_apply_adam(actor_opt, state.actor, g["actor"]),
        proxy_q=q, proxy_q_target=optax.incremental_update(q.params, state.proxy_q_target, config.tau),
        int_q=qc, int_q_target=optax.incremental_update(qc.params, state.int_q_target, config.tau),
        temperature=_apply_adam(alpha_opt, state.temperature, g["temperature"]),
    ), metrics


_separate_jit = jax.jit(separate_losses_step)


class _SeparateLosses:
    """Module-like wrapper so the unfused HACO update runs through the same measurement."""

    create = staticmethod(haco.create)
    update = staticmethod(lambda state, batch: _separate_jit(state, haco._select_batch(batch, 0)))
    update_many = staticmethod(lambda state, batches: jax.lax.scan(separate_losses_step, state, haco._select_batch(batches, 1)))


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
        for algo, module, cfg in (("HACO", haco, haco_cfg), ("HACO-unfused", _SeparateLosses, haco_cfg),
                                  ("SAC", sac, sac_cfg)):
            for mode, fn, batch, per_call in (
                ("update", module.update, one, 1),
                (f"update_many(K={args.k})", module.update_many, many, args.k),
            ):
                if algo == "HACO-unfused" and per_call > 1:
                    continue  # the unfused reference is measured as single jitted updates only
                state = module.create(cfg, args.obs_dim, args.act_dim, seed=0)
                compile_s, ups = measure(fn, state, batch, per_call, args.seconds)
                rows.append({"algo": algo, "batch_size": batch_size, "mode": mode,
                             "updates_per_s": ups, "compile_s": compile_s})
                print(f"  measured {algo:12s} B={batch_size:5d} {mode:18s} {ups:7.2f} updates/s", flush=True)
    for row in rows:
        ref = next(r for r in rows if r["algo"] == "SAC" and r["batch_size"] == row["batch_size"] and r["mode"] == row["mode"])
        row["ratio_to_sac"] = row["updates_per_s"] / ref["updates_per_s"]

    header = f"{'algo':13s} {'batch':>6s} {'mode':19s} {'updates/s':>10s} {'vs SAC':>7s} {'compile s':>10s}"
    print("\n" + header + "\n" + "-" * len(header))
    for r in rows:
        print(f"{r['algo']:13s} {r['batch_size']:6d} {r['mode']:19s} {r['updates_per_s']:10.2f} {r['ratio_to_sac']:7.2f} {r['compile_s']:10.2f}")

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
