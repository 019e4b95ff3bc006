"""``haco sweep SPEC [--address ADDR] [--num-cpus N] [--cpus-per-trial C] [--sequential] [--dry-run]``."""

from __future__ import annotations

import argparse
import os
import shlex

from haco_jax.config.flags import CLIError

SUMMARY = "run a grid of haco train trials (methods x variants x seeds) from a JSON / TOML spec, on Ray"


def add_sweep_parser(command) -> argparse.ArgumentParser:
    """The ``sweep`` subcommand; ``command(name, summary, usage)`` makes a subparser."""
    p = command(
        "sweep",
        SUMMARY,
        "haco sweep [-h] SPEC [--address ADDR] [--num-cpus N] [--cpus-per-trial C] [--sequential] [--dry-run]",
    )
    p.add_argument("spec", metavar="SPEC", help="the sweep spec (.json or .toml; see haco_jax/sweep/spec.py)")
    p.add_argument("--address", metavar="ADDR", help="join this Ray cluster (default: start a local Ray here)")
    p.add_argument("--num-cpus", type=int, metavar="N", help="CPUs of the local Ray (default: this machine's cores)")
    p.add_argument("--cpus-per-trial", type=float, metavar="C", help="Ray CPUs per trial (default: the spec's, 1)")
    p.add_argument("--sequential", action="store_true", help="no Ray: run the trials one after another here")
    p.add_argument("--dry-run", action="store_true", help="print each trial's state and command; run nothing")
    return p


def make_executor(address=None, num_cpus=None, cpus_per_trial: float = 1.0, max_retries: int = 3, sequential=False):
    """A :class:`RayExecutor` (one error line when Ray is missing) or, with ``sequential``, a
    :class:`SequentialExecutor`."""
    from haco_jax.sweep.executor import RayExecutor, SequentialExecutor, ray_available

    if sequential:
        return SequentialExecutor()
    if not ray_available():
        raise CLIError("Ray is not installed: pip install -e '.[ray]' (or run with --sequential)")
    if num_cpus is not None and num_cpus < 1:
        raise CLIError("--num-cpus must be >= 1")
    if cpus_per_trial <= 0:
        raise CLIError("--cpus-per-trial must be > 0")
    return RayExecutor(address, num_cpus, cpus_per_trial, max_retries)


def trial_state(trial) -> str:
    from haco_jax.sweep.trials import resumable

    if trial.done():
        return "skip (finished)"
    if trial.run_dir is not None and resumable(trial.path(trial.run_dir)):
        return "resume"
    return "start"


def cmd_sweep(args) -> int:
    from haco_jax.sweep.executor import run_trials
    from haco_jax.sweep.spec import SpecError, load_spec

    try:
        spec = load_spec(args.spec)
    except SpecError as err:
        raise CLIError(str(err)) from None
    trials = spec.trials(os.getcwd())
    if args.dry_run:
        for t in trials:
            print(f"{t.name}: {trial_state(t)}: {shlex.join(t.command())}")
        return 0
    cpus = spec.cpus_per_trial if args.cpus_per_trial is None else args.cpus_per_trial
    executor = make_executor(args.address, args.num_cpus, cpus, spec.max_retries, args.sequential)
    print(f"sweep {args.spec}: {len(trials)} trials under {spec.run_root} ({executor.name})", flush=True)
    try:
        status = run_trials(trials, executor, echo=lambda line: print(line, flush=True))
    finally:
        executor.close()
    bad = {k: v for k, v in status.items() if v not in ("ok", "skipped")}
    counts = {s: sum(v == s for v in status.values()) for s in ("ok", "skipped")}
    print(f"sweep done: {counts['ok']} ran, {counts['skipped']} skipped, {len(bad)} did not finish", flush=True)
    for name, state in bad.items():
        print(f"  {name}: {state}", flush=True)
    return 1 if bad else 0
