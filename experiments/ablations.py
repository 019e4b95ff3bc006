"""Reproduce the paper's ablations (Table 2) with the simulated human.

    SDL_VIDEODRIVER=offscreen JAX_PLATFORMS=cpu python experiments/ablations.py \
        [--seeds 3] [--steps 30000] [--only rare-long,constant-cost,no-int-q,haco] \
        [--parallel N] [--address RAY_ADDR | --sequential] [--out results/ablations] [--main-out results/main] \
        [--tiny] [--extra "..."]

Variants (each ``haco train`` with the paper's defaults plus):

* (a) ``rare-long``: ``--gate.style rare-long`` (the human intervenes less often, for longer);
* (b) ``constant-cost``: ``--haco.cost_fn constant`` (no cosine-similarity intervention cost);
* (c) ``no-int-q``: ``--haco.use_intervention_q false`` (no intervention minimisation);
* ``haco``: the baseline row. Reuses ``<main-out>/runs/<main-prefix>-s<k>`` (default ``haco-s<k>``,
  from ``experiments/main.py``) when it finished with the same ``--steps`` and its
  ``config.json`` holds every ``--extra`` flag's value; otherwise runs it under ``<out>/runs``.

Same seeds / budget / skip-if-done / resume and the same runner (Ray when installed:
``--parallel`` / ``--cpus-per-trial`` / ``--address``; else ``--sequential``) as ``main.py``. Writes
``<out>/table.md``, ``<out>/table.json`` (test return, test cost, test success, test safe success;
mean ± std over seeds, the paper's numbers beside) and ``<out>/commands.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root

from experiments.common.jobs import TINY_HACO, add_runner_args, haco_job, haco_run_dir, seeds_from_args, split_flags
from experiments.common.log import run_and_log
from experiments.common.paper import PAPER_TABLE2
from experiments.common.tables import (
    TABLE2_COLUMNS,
    Row,
    aggregate,
    load_summary,
    paper_row,
    read_json,
    table_seeds,
    write_table,
)

VARIANTS = {
    "rare-long": ("(a) Human intervenes less frequently", ["--gate.style", "rare-long"]),
    "constant-cost": ("(b) W/o cosine similarity intervention cost", ["--haco.cost_fn", "constant"]),
    "no-int-q": ("(c) W/o intervention minimization", ["--haco.use_intervention_q", "false"]),
    "haco": ("HACO", []),
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seed-start", type=int, default=0)
    p.add_argument("--steps", type=int, default=30_000)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--only", default=",".join(VARIANTS), help=f"comma-separated subset of {tuple(VARIANTS)}")
    add_runner_args(p)
    p.add_argument("--out", default="results/ablations")
    p.add_argument("--main-out", default="results/main", help="where main.py's HACO runs live (reused)")
    p.add_argument("--main-prefix", default="haco", help="run-name prefix of the reused HACO runs (<prefix>-s<k>)")
    p.add_argument("--extra", default="", help="extra flags for every `haco train` (one quoted string)")
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--table-only", action="store_true")
    args = p.parse_args(argv)
    args.only = [v.strip() for v in args.only.split(",") if v.strip()]
    bad = sorted(set(args.only) - set(VARIANTS))
    if bad:
        p.error(f"--only: unknown variants {bad}; choose from {tuple(VARIANTS)}")
    return args


def config_holds(config: dict, flags: list) -> bool:
    """Whether a run's ``config.json`` dict holds the value of every ``--method`` /
    ``--<section>.<field>`` flag in ``flags``, each parsed as ``haco train`` parses it
    (:func:`haco_jax.config.flags.train_flag_parser`, ``section_changes``); flags that do not parse
    count as a mismatch."""
    from haco_jax.config.flags import CLIError, section_changes, section_classes, train_flag_parser

    try:
        args = train_flag_parser().parse_args(flags)
        given = {section: section_changes(args, section, cls) for section, cls in section_classes().items()}
    except CLIError:
        return False
    if args.method is not None and config.get("method") != args.method:
        return False
    return all(
        field in (config.get(section) or {}) and json.loads(json.dumps(value)) == config[section][field]
        for section, changes in given.items()
        for field, value in changes.items()
    )


def reusable_main_run(args, seed: int):
    """``<main-out>/runs/<main-prefix>-s<seed>`` if it finished with ``--steps`` env steps and its
    config holds the ``--extra`` flags (:func:`config_holds`), else None."""
    run_dir = haco_run_dir(args.main_out, args.main_prefix, seed)
    summary = load_summary(run_dir)
    if summary is None:
        return None
    config = read_json(os.path.join(run_dir, "config.json")) or {}
    if config.get("run", {}).get("total_steps") != args.steps or summary.get("env_steps") != args.steps:
        return None
    if not config_holds(config, split_flags(args.extra)):
        return None
    return run_dir


def run_dir_for(args, variant: str, seed: int) -> str:
    if variant == "haco":
        reused = reusable_main_run(args, seed)
        if reused is not None:
            return reused
    return haco_run_dir(args.out, variant, seed)


def build_jobs(args, seeds) -> list:
    flags = (TINY_HACO if args.tiny else []) + split_flags(args.extra)
    eval_episodes = None if args.tiny else args.eval_episodes
    jobs = []
    for variant in args.only:
        for s in seeds:
            if variant == "haco" and reusable_main_run(args, s) is not None:
                continue
            jobs.append(haco_job(args.out, variant, s, args.steps, VARIANTS[variant][1] + flags, eval_episodes))
    return jobs


def finished_runs(args, seeds) -> dict:
    """``{variant: [(seed, run folder, summary), ...]}``: the finished runs the table reads."""
    found = {}
    for variant in VARIANTS:
        read = [(s, d, load_summary(d)) for s, d in ((s, run_dir_for(args, variant, s)) for s in seeds)]
        found[variant] = [run for run in read if run[2] is not None]
    return found


def build_rows(finished: dict) -> list:
    """Table 2's rows (ours beside the paper's) from :func:`finished_runs`."""
    rows = []
    for variant, (label, _) in VARIANTS.items():
        summaries = [summary for _, _, summary in finished[variant]]
        rows.append(Row(label, "ours", aggregate(summaries, TABLE2_COLUMNS), len(summaries)))
        rows.append(paper_row(variant, PAPER_TABLE2, label))
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    seeds = seeds_from_args(args.seeds, args.seed_start)
    os.makedirs(os.path.join(args.out, "runs"), exist_ok=True)
    jobs = build_jobs(args, seeds)
    run_and_log(jobs, args, args.out, "experiments/ablations.py", argv, args.table_only)
    seeds = table_seeds(seeds, os.path.join(args.out, "runs"), os.path.join(args.main_out, "runs"))
    finished = finished_runs(args, seeds)
    reused = [s for s in seeds if reusable_main_run(args, s)]
    footer = (
        "Test columns: the deterministic policy alone on the test scenes (success = arrival, safe "
        "success = arrival with zero episode cost). Mean ± population std over seeds. The paper "
        "reports single numbers for (a)-(c) and no safe success."
    )
    if reused:
        footer += f"\nHACO row reuses {args.main_out}/runs/{args.main_prefix}-s{{{','.join(map(str, reused))}}}."
    md = write_table(args.out, build_rows(finished), TABLE2_COLUMNS, "Table 2: ablations, simulated human", footer)
    with open(os.path.join(args.out, "runs.json"), "w") as f:
        json.dump({v: [run_dir for _, run_dir, _ in runs] for v, runs in finished.items()}, f, indent=2)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
