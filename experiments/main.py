"""Reproduce the paper's main table (Table 1) with the simulated human.

    SDL_VIDEODRIVER=offscreen JAX_PLATFORMS=cpu python experiments/main.py \
        [--seeds 3] [--steps 30000] [--sac-steps 200000] [--only haco,sac,bc,expert] \
        [--parallel N] [--cpus-per-trial C] [--address RAY_ADDR | --sequential] [--out results/main] [--tiny] \
        [--extra "--haco.batch_size 256"]

Rows (mean ± std over seeds, population std):

* **Expert**: the rule-based expert driving the 50 test scenes (``<out>/runs/expert``).
* **SAC-RS**: ``haco train --method sac-rs`` per seed, ``--sac-steps`` env steps; reported at
  ``--steps`` (30K, HACO's budget) and at the end (the issue asks for both).
* **BC**: expert demos (``experiments/collect_demos.py``, ``--demo-steps`` 36K, collected once
  to ``--demos``), ``haco train --method bc`` per seed (offline, ``--bc-steps`` gradient steps),
  evaluated on the 50 test scenes.
* **HACO**: ``haco train`` per seed with the paper's defaults, ``--steps`` env steps, final eval
  on all 50 test scenes.
* **HG-DAgger**, **IWR**: ``haco train --method hg-dagger|iwr`` per seed with the same simulated
  human: the paper's warm-up on the first ``--il-warmup-rows`` (30K) expert demos (``--demos``,
  after them), then ``--il-steps`` (20K) env steps: its 50K of data; not in the default
  ``--only``. ``--il-warmup-rows 0``: no warm-up (then give ``--il-steps 50000``).
* **PPO-RS**, **SAC-Lag**, **PPO-Lag**, **CPO**: ``haco train --method ppo-rs|sac-lag|ppo-lag|cpo``
  per seed without a human, ``--ppo-steps`` (PPO family, paper 1M) or ``--sac-steps`` env steps,
  reported at ``--steps`` and at the end, as SAC-RS; not in the default ``--only``.
* **GAIL** (``--gail-steps`` env steps, reported at ``--steps`` and at the end) and **CQL**
  (offline, ``--cql-steps`` gradient steps) on the expert demos (``--demos``), after them; not in
  the default ``--only``.

The paper's numbers are printed under ours. Every run goes to ``<out>/runs/<name>/`` and is
skipped when its ``summary.json`` exists (interrupted HACO runs are resumed), so the script can
be rerun or run piecemeal (``--only``). The runs are Ray tasks (``haco_jax.sweep``) when Ray is
installed (``pip install -e '.[ray]'``): a local Ray with ``--parallel`` runs at once (default: one per
core), or the cluster at ``--address``; a run whose worker dies is retried and resumes. Without Ray
(or with ``--sequential``) they run one after another. Each run prints one progress line when it
starts, every 10% of its env steps (with elapsed time and ETA) and when it ends; BC waits for the
demos. ``--table-only`` just rebuilds the table. Writes
``<out>/table.md``, ``<out>/table.json`` and ``<out>/commands.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root

from experiments.check_expert import run_expert
from experiments.common.jobs import (
    TINY_DEMO_LEARNERS,
    TINY_HACO,
    TINY_IL,
    TINY_NO_HUMAN,
    TINY_RUN,
    TINY_SAC,
    add_runner_args,
    demos_job,
    haco_job,
    sac_job,
    seeds_from_args,
    split_flags,
    train_job,
)
from experiments.common.log import run_and_log
from experiments.common.paths import DEFAULT_DEMOS, repo_path, section
from experiments.common.table1 import FOOTER, NO_HUMAN, ON_DEMOS, build_rows
from experiments.common.tables import TABLE1_COLUMNS, load_summary, table_seeds, write_table

METHODS = ("expert", "sac", "haco", "pvp", "hg-dagger", "iwr", *NO_HUMAN, *ON_DEMOS)
#: PVP's tiny-run flags (the smoke tests).
TINY_PVP = ["--pvp.hidden_sizes", "16,16", "--pvp.batch_size", "16", "--pvp.learning_starts", "50", *TINY_RUN]
DEFAULT_ONLY = ("expert", "sac", "bc", "haco")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3, help="number of seeds (seed-start .. seed-start+N-1)")
    p.add_argument("--seed-start", type=int, default=0)
    p.add_argument("--steps", type=int, default=30_000, help="HACO env steps (and SAC-RS report step)")
    p.add_argument("--sac-steps", type=int, default=200_000, help="SAC-RS / SAC-Lag env steps")
    p.add_argument("--ppo-steps", type=int, default=1_000_000, help="PPO-RS / PPO-Lag / CPO env steps (paper: 1M)")
    p.add_argument("--bc-steps", type=int, default=200_000, help="BC gradient steps (paper: 200K)")
    p.add_argument("--demo-steps", type=int, default=36_000)
    p.add_argument("--gail-steps", type=int, default=200_000, help="GAIL env steps (its generator's interaction)")
    p.add_argument(
        "--cql-steps", type=int, default=300_000, help="CQL gradient steps (the first 200K: the paper's BC warm-up)"
    )
    p.add_argument("--demos", default=DEFAULT_DEMOS, help="expert demo buffer (.npz); collected if missing")
    p.add_argument("--eval-episodes", type=int, default=50, help="final test scenes per run")
    p.add_argument(
        "--il-steps", type=int, default=20_000, help="HG-DAgger / IWR env steps after the warm-up (paper: 4 x 5K)"
    )
    p.add_argument(
        "--il-warmup-rows",
        type=int,
        default=30_000,
        help="HG-DAgger / IWR warm-up: the first N expert demos, behaviour-cloned first (paper: 30K; 0: none)",
    )
    p.add_argument("--only", default=",".join(DEFAULT_ONLY), help=f"comma-separated subset of {METHODS}")
    add_runner_args(p)
    p.add_argument("--out", default="results/main")
    p.add_argument("--extra", default="", help="extra flags for every `haco train` (one quoted string)")
    p.add_argument("--sac-extra", default="", help="extra flags for every SAC-RS run")
    p.add_argument("--bc-extra", default="", help="extra flags for every BC run (e.g. '--bc.batch_size 64')")
    p.add_argument("--tiny", action="store_true", help="tiny nets and evals (smoke tests only)")
    p.add_argument("--table-only", action="store_true", help="do not run anything; rebuild the table")
    args = p.parse_args(argv)
    only = [m.strip() for m in args.only.split(",") if m.strip()]
    bad = sorted(set(only) - set(METHODS))
    if bad:
        p.error(f"--only: unknown methods {bad}; choose from {METHODS}")
    args.only = only
    return args


def build_jobs(args, seeds) -> list:
    haco_flags = (TINY_HACO if args.tiny else []) + split_flags(args.extra)
    sac_flags = (TINY_SAC if args.tiny else []) + split_flags(args.sac_extra)
    eval_episodes = None if args.tiny else args.eval_episodes
    jobs = []
    if "haco" in args.only:
        jobs += [haco_job(args.out, "haco", s, args.steps, haco_flags, eval_episodes) for s in seeds]
    if "pvp" in args.only:  # PVP (Peng et al. 2023): the same human, budget and evaluation as HACO
        flags = ["--method", "pvp", *(TINY_PVP if args.tiny else []), *split_flags(args.extra)]
        jobs += [train_job(args.out, f"pvp-s{s}", s, args.steps, flags, eval_episodes) for s in seeds]
    if "sac" in args.only:
        jobs += [sac_job(args.out, s, args.sac_steps, [args.steps], sac_flags, eval_episodes) for s in seeds]
    il_warmup = args.il_warmup_rows > 0
    for method in ("hg-dagger", "iwr"):
        if method in args.only:
            sec = section(method)
            demos, rows = repo_path(args.demos), str(args.il_warmup_rows)
            warmup = [f"--{sec}.warmup_demos", demos, f"--{sec}.warmup_rows", rows] if il_warmup else []
            flags = [
                "--method",
                method,
                *warmup,
                *(TINY_IL[method] if args.tiny else []),
                *split_flags(args.extra),
            ]
            after = ("demos",) if il_warmup else ()
            jobs += [
                train_job(args.out, f"{method}-s{s}", s, args.il_steps, flags, eval_episodes, after=after)
                for s in seeds
            ]
    for method, (_, budget, eval_every) in NO_HUMAN.items():
        if method in args.only:
            flags = [
                "--method",
                method,
                "--run.eval_every",
                str(eval_every),
                "--run.report_at",
                str(args.steps),
                *(TINY_NO_HUMAN[method] if args.tiny else []),
                *split_flags(args.extra),
            ]
            steps = getattr(args, budget)
            jobs += [train_job(args.out, f"{method}-s{s}", s, steps, flags, eval_episodes) for s in seeds]
    if any(m in args.only for m in ON_DEMOS) or (il_warmup and {"hg-dagger", "iwr"} & set(args.only)):
        jobs.append(demos_job(args.demos, args.demo_steps, os.path.join(args.out, "runs")))
    for method, (_, budget, eval_every) in ON_DEMOS.items():
        if method in args.only:
            report = ["--run.report_at", str(args.steps)] if method == "gail" else []
            flags = [
                "--method",
                method,
                f"--{method}.demos",
                repo_path(args.demos),
                "--run.eval_every",
                str(eval_every),
                *report,
                *(TINY_DEMO_LEARNERS[method] if args.tiny else []),
                *split_flags(args.bc_extra if method == "bc" else args.extra),
            ]
            steps = getattr(args, budget)
            jobs += [
                train_job(args.out, f"{method}-s{s}", s, steps, flags, eval_episodes, after=("demos",)) for s in seeds
            ]
    return jobs


def main(argv=None) -> int:
    args = parse_args(argv)
    seeds = seeds_from_args(args.seeds, args.seed_start)
    os.makedirs(os.path.join(args.out, "runs"), exist_ok=True)
    jobs = build_jobs(args, seeds)
    notes = []
    if not args.table_only and "expert" in args.only and load_summary(os.path.join(args.out, "runs", "expert")) is None:
        s = run_expert(os.path.join(args.out, "runs", "expert"), 2 if args.tiny else args.eval_episodes)
        print(f"expert: success {s['test']['success_rate']:.2f}, cost {s['test']['mean_cost']:.2f}")
        notes.append(f"ran: the expert row in-process (`{args.out}/runs/expert`)")
    run_and_log(jobs, args, args.out, "experiments/main.py", argv, args.table_only, notes)
    md = write_table(
        args.out,
        build_rows(args.out, args.steps, table_seeds(seeds, os.path.join(args.out, "runs"))),
        TABLE1_COLUMNS,
        "Table 1: SafeDriving, simulated human",
        FOOTER,
    )
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
