"""HACO update throughput (bf16 and f32 products) vs a two-critic SAC update, and act latency.

Measures, on random batches (obs dim 260, action dim 2, 256-256 MLPs, batch 1024 by default),
interleaved over ``--rounds`` rounds so that a slow spell of the machine hits every row alike:

  * updates/s of one jitted ``update`` per call and of ``update_many`` (K updates per call) for
    HACO with ``matmul_dtype`` bfloat16 and float32, the unfused HACO update (the four separate
    losses, f32) and the SAC(-RS) update on the same networks (f32, ``haco_jax.learners.sac``);
  * sbx's SAC (``pip install -e '.[bench]'``) at the same network sizes and batch, in the same
    process, when ``sbx`` is importable (its jitted ``_train`` on pre-sampled data);
  * ``train_state.act`` latency on one observation, next to a jit that takes the whole state,
    with inline dispatch (what the ``haco`` CLI sets) and JAX's default async dispatch, each in
    its own process (``--act-only``: just this, into ``bench/results/act_latency.json``).

  * the other off-policy learners (``--only``: CQL, PVP, SAC-Lag, IWR (HG-DAgger's update),
    GAIL) with ``matmul_dtype`` bfloat16 and float32, each by ``update`` and ``update_many``, on
    the same batch size (``--batch-size``; CQL's own is 256 and its block 25: ``--only cql
    --batch-size 256 --k 25`` for its projection).

Reports medians over rounds, the median per-round ratio to SAC f32 in the same mode and, for a
learner measured in both dtypes, the median per-round ratio of each row to the same learner's
float32 row in the same mode (``ratio_to_own_f32``: the fast path's speed-up, same run). CQL rows
also give the hours of the paper's 300K gradient steps at the measured rate. The load average
(``/proc/loadavg``) before and after the measurement is recorded. Prints a table and writes
``bench/results/update_throughput.json`` (``--out``). The measured rows (batches, runners) are
built in ``bench/update_rows.py``.

    python bench/update_throughput.py [--batch-size 1024] [--k 10] [--rounds 5] [--seconds 3] [--only haco,cql,...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys

import jax
import numpy as np
from report import command_line, write_json
from update_rows import LEARNER_ROWS, Runner, haco_runners, learner_runners, random_batch, sac_runners, sbx_runners

from haco_jax.config import HACOConfig, detect_matmul_dtype, to_dict

#: CQL's gradient steps in the paper's schedule (200K BC iterations, then 100K CQL steps).
CQL_STEPS = 300_000


ACT_CODE = """
import functools, json, sys, time
import jax, jax.numpy as jnp, numpy as np
from haco_jax.jax_setup import configure_dispatch
if sys.argv[1] == "inline":
    configure_dispatch()  # what the haco CLI does
from haco_jax import train_state as haco
from haco_jax.config import HACOConfig
from haco_jax.learners import haco as haco_learner
obs_dim, act_dim, calls = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
state = haco_learner.create(HACOConfig(), obs_dim, act_dim, seed=0)
obs = np.random.default_rng(1).normal(size=obs_dim).astype(np.float32)

@functools.partial(jax.jit, static_argnames=("deterministic",))
def whole_state(state, obs, key, deterministic=False):
    mean, log_std = haco.networks(state.config, state.act_dim)[0].apply(state.actor.params, obs)
    key, sub = jax.random.split(key)
    return jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(sub, mean.shape)), key

fns = {"act": lambda k: haco.act(state, obs, k), "whole_state_jit": lambda k: whole_state(state, jnp.asarray(obs), k)}
times = {name: [] for name in fns}
key = jax.random.PRNGKey(0)
for _ in range(3):  # interleaved repeats
    for name, fn in fns.items():
        for _ in range(100):
            action, key = fn(key)
            np.asarray(action)
        for _ in range(calls // 3):
            t0 = time.perf_counter()
            action, key = fn(key)
            np.asarray(action)
            times[name].append(time.perf_counter() - t0)
print(json.dumps({name: float(np.median(t)) for name, t in times.items()}))
"""


def act_latency(obs_dim, act_dim, calls=3000):
    """Median seconds per call on one observation, for ``train_state.act`` (actor parameters
    only) and a jit that takes the whole state, each with inline dispatch (what the ``haco``
    CLI sets, :func:`haco_jax.jax_setup.configure_dispatch`) and with JAX's default async dispatch;
    each mode in its own process (the setting is per process)."""
    out = {}
    for mode in ("inline", "async"):
        env = {k: v for k, v in os.environ.items() if k != "JAX_CPU_ENABLE_ASYNC_DISPATCH"}
        text = subprocess.run(
            [sys.executable, "-c", ACT_CODE, mode, str(obs_dim), str(act_dim), str(calls)],
            check=True,
            capture_output=True,
            text=True,
            env=env,
        ).stdout
        for name, seconds in json.loads(text.strip().splitlines()[-1]).items():
            out[f"{name} ({mode} dispatch)"] = seconds
    return out


def print_latency(latency: dict) -> None:
    print("\nact latency, one observation (median):")
    for name, seconds in latency.items():
        print(f"  {name:36s} {seconds * 1e6:7.1f} us")


def act_only(args, argv) -> None:
    latency = act_latency(args.obs_dim, args.act_dim)
    print_latency(latency)
    write_json(
        os.path.join(os.path.dirname(__file__), "results", "act_latency.json"),
        {"command": command_line(__file__, argv), "obs_dim": args.obs_dim, "act_latency_s": latency},
    )


#: The row groups of ``--only``.
GROUPS = ("haco", "sac", *LEARNER_ROWS, "sbx")


def load_average() -> str:
    """The 1-, 5- and 15-minute load averages (``/proc/loadavg``), as ``uptime`` prints them."""
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "unknown"


def result_row(x: Runner, runners: list, batch_size: int) -> dict:
    """The JSON row of runner ``x``: median updates/s, the median per-round ratios to SAC f32 and
    (if measured) to the same learner's float32 row in the same mode, and for CQL the hours of
    :data:`CQL_STEPS` gradient steps."""
    ref = next(y for y in runners if y.name == "SAC float32" and y.mode == x.mode)
    row = {
        "algo": x.name,
        "mode": x.mode,
        "batch_size": batch_size,
        "updates_per_s": statistics.median(x.samples),
        "rounds": x.samples,
        "ratio_to_sac_f32": statistics.median([a / b for a, b in zip(x.samples, ref.samples)]),
        "compile_s": x.compile_s,
    }
    own = [y for y in runners if x.group and y.group == x.group and y.dtype == "float32" and y.mode == x.mode]
    if own:
        row["ratio_to_own_f32"] = statistics.median([a / b for a, b in zip(x.samples, own[0].samples)])
    if x.group == "CQL":
        row["hours_for_300k"] = CQL_STEPS / row["updates_per_s"] / 3600
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--obs-dim", type=int, default=260)
    parser.add_argument("--act-dim", type=int, default=2)
    parser.add_argument("--k", type=int, default=10, help="updates per update_many call")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved measurement rounds")
    parser.add_argument("--seconds", type=float, default=3.0, help="timing window per row and round")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "update_throughput.json"))
    parser.add_argument(
        "--act-only", action="store_true", help="measure only the act latency, into bench/results/act_latency.json"
    )
    parser.add_argument(
        "--only",
        default=",".join(GROUPS),
        help=f"comma-separated row groups to measure, of {','.join(GROUPS)} (default: all; SAC f32 always)",
    )
    parser.add_argument("--no-latency", action="store_true", help="skip the act latency processes")
    args = parser.parse_args(argv)
    if args.act_only:
        return act_only(args, argv)
    only = [g for g in args.only.split(",") if g]
    unknown = sorted(set(only) - set(GROUPS))
    if unknown:
        parser.error(f"--only: unknown groups {unknown}; choose from {GROUPS}")

    rng = np.random.default_rng(0)
    one = random_batch(rng, args.batch_size, args.obs_dim, args.act_dim)
    many = random_batch(rng, args.batch_size, args.obs_dim, args.act_dim, leading=(args.k,))
    sizes = (args.batch_size, args.obs_dim, args.act_dim, args.k, one, many)
    load_before = load_average()
    runners = list(haco_runners(*sizes)) if "haco" in only else []
    runners += [r for r in sac_runners(*sizes) if "sac" in only or r.name == "SAC float32"]
    for name in LEARNER_ROWS:
        if name in only:
            runners += list(learner_runners(name, *sizes, rng))
    if "sbx" in only:
        runners += list(sbx_runners(args.batch_size, args.obs_dim, args.act_dim, args.k, rng))
    print(f"compiled {len(runners)} rows; {args.rounds} rounds of {args.seconds:.0f} s each", flush=True)
    for r in range(args.rounds):
        rates = [f"{x.name} {x.mode}: {x.measure(args.seconds):.1f}" for x in runners]
        print(f"  round {r + 1}: " + "; ".join(rates), flush=True)
    load_after = load_average()

    rows = [result_row(x, runners, args.batch_size) for x in runners]
    latency = {} if args.no_latency else act_latency(args.obs_dim, args.act_dim)

    header = (f"{'algo':22s} {'mode':18s} {'updates/s':>10s} {'vs SAC f32':>11s} {'vs own f32':>11s} "
              f"{'compile s':>10s}")  # fmt: skip
    print(
        f"\nbatch {args.batch_size}, obs {args.obs_dim}, medians over {args.rounds} rounds; load average "
        f"{load_before} before, {load_after} after\n{header}\n" + "-" * len(header)
    )
    for r in rows:
        own = r.get("ratio_to_own_f32")
        print(
            f"{r['algo']:22s} {r['mode']:18s} {r['updates_per_s']:10.2f} "
            f"{r['ratio_to_sac_f32']:11.2f} {'' if own is None else f'{own:.2f}':>11s} {r['compile_s']:10.2f}"
        )
    for r in rows:
        if "hours_for_300k" in r:
            print(f"{r['algo']} {r['mode']}: {CQL_STEPS} gradient steps in {r['hours_for_300k']:.2f} h")
    if latency:
        print_latency(latency)

    result = {
        "command": command_line(__file__, argv),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "detected_matmul_dtype": detect_matmul_dtype(),
        },
        "obs_dim": args.obs_dim,
        "act_dim": args.act_dim,
        "k": args.k,
        "rounds": args.rounds,
        "seconds_per_round": args.seconds,
        "haco_config": to_dict(HACOConfig(batch_size=args.batch_size)),
        "only": only,
        "load_average": {"before": load_before, "after": load_after},
        "rows": rows,
        "act_latency_s": latency,
    }
    print()
    write_json(args.out, result)


if __name__ == "__main__":
    main()
