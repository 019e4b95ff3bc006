"""The scripts' jobs: sweep trials run from the repository (``run_jobs``: ``haco_jax.sweep`` on Ray
when it is installed, else one after another), their runner flags, the HACO / SAC-RS / BC /
train / demos command builders and the ``--tiny`` flag sets of the smoke tests."""

from __future__ import annotations

import os
import shlex
from typing import Callable, Optional, Sequence

from experiments.common.paths import PY, REPO, repo_path, section
from haco_jax.sweep.trials import Trial, resumable

# A job is a sweep trial (haco_jax/sweep/trials.py: the skip / resume rules live there, in one place).
Job = Trial


def make_job(name: str, cmd: list, done_path: str, log_path: str, after: tuple = (), run_dir=None) -> Job:
    """A :class:`Job` run from the repository (``cwd`` = :data:`REPO`); ``done_path`` and
    ``log_path`` are relative to this process's working directory, ``run_dir`` to :data:`REPO`."""
    return Job(name, cmd, os.path.abspath(done_path), os.path.abspath(log_path), tuple(after), run_dir, None, REPO)


def add_runner_args(p) -> None:
    """``--parallel`` / ``--cpus-per-trial`` / ``--address`` / ``--sequential``: how the jobs run."""
    p.add_argument(
        "--parallel",
        type=int,
        default=None,
        help="runs at once on the local Ray (it gets PARALLEL x --cpus-per-trial CPUs; default: this machine's cores)",
    )
    p.add_argument("--cpus-per-trial", type=float, default=1.0, help="Ray CPUs per run (default 1)")
    p.add_argument("--address", default=None, help="run on this Ray cluster (default: a local Ray)")
    p.add_argument("--sequential", action="store_true", help="no Ray: one run after another (also without Ray)")


def make_executor(args, echo: Callable[[str], None] = print):
    """A Ray executor when Ray is importable (and not ``--sequential``), else the sequential one."""
    from haco_jax.sweep import RayExecutor, SequentialExecutor, ray_available

    if args.sequential or not ray_available():
        if not args.sequential:
            echo("Ray is not installed (pip install -e '.[ray]'): running the jobs one after another")
        return SequentialExecutor()
    if args.parallel is not None and args.parallel < 1:
        raise SystemExit("--parallel must be >= 1")
    cpus = None if args.parallel is None or args.address else max(1, int(round(args.parallel * args.cpus_per_trial)))
    return RayExecutor(args.address, cpus, args.cpus_per_trial)


def run_jobs(jobs: Sequence[Job], executor, echo: Callable[[str], None] = print, poll_s: float = 2.0) -> dict:
    """Run the not-yet-done jobs on ``executor`` (:func:`make_executor`), respecting ``after``; one
    progress line per job event. Returns ``{name: "skipped" | "ok" | "failed (...)" | "blocked"}``."""
    from haco_jax.sweep import run_trials

    return run_trials(jobs, executor, echo=echo, poll_s=poll_s)


TINY_RUN = ["--run.eval_every", "100", "--run.eval_episodes", "1", "--run.final_eval_episodes", "2",
            "--run.checkpoint_every", "0", "--run.tensorboard", "false", "--run.progress", "false"]  # fmt: skip
TINY_HACO = ["--haco.hidden_sizes", "16,16", "--haco.batch_size", "16", "--haco.learning_starts", "50", *TINY_RUN]
TINY_SAC = ["--sac.hidden_sizes", "16,16", "--sac.batch_size", "16", "--sac.learning_starts", "50", *TINY_RUN]
TINY_IL = {
    m: [f"--{section(m)}.hidden_sizes", "16,16", f"--{section(m)}.batch_size", "16", *TINY_RUN]
    for m in ("hg-dagger", "iwr")
}
TINY_ON_POLICY = ["hidden_sizes", "16,16", "rollout_length", "50", "minibatch_size", "25", "epochs", "2"]
TINY_NO_HUMAN = {
    m: [f"--{section(m)}.{k}" if i % 2 == 0 else k for i, k in enumerate(TINY_ON_POLICY)] + TINY_RUN
    for m in ("ppo-rs", "ppo-lag", "cpo")
}
TINY_NO_HUMAN["sac-lag"] = [*(f.replace("--sac.", "--sac_lag.") for f in TINY_SAC)]
TINY_DEMO_LEARNERS = {
    "gail": ["--gail.hidden_sizes", "16,16", "--gail.disc_hidden_sizes", "16,16", "--gail.batch_size", "16",
             "--gail.learning_starts", "50", *TINY_RUN],
    "cql": ["--cql.hidden_sizes", "16,16", "--cql.batch_size", "16", "--cql.bc_iterations", "50",
            "--cql.num_sampled_actions", "2", *TINY_RUN],
    "bc": ["--bc.hidden_sizes", "16,16", "--bc.update_block", "50", *TINY_RUN],
}  # fmt: skip


def haco_run_dir(root: str, variant: str, seed: int) -> str:
    return os.path.join(root, "runs", f"{variant}-s{seed}")


def train_job(
    root: str,
    name: str,
    seed: int,
    steps: int,
    flags: Sequence[str] = (),
    final_eval_episodes: Optional[int] = None,
    after: tuple = (),
) -> Job:
    """``haco train`` of run ``<root>/runs/<name>`` (``--resume`` when an interrupted run is there),
    started after the jobs named in ``after``."""
    run_dir = os.path.join(root, "runs", name)
    eval_flags = [] if final_eval_episodes is None else ["--run.final_eval_episodes", str(final_eval_episodes)]
    if resumable(run_dir):
        cmd = [PY, "-m", "haco_jax.cli", "train", "--resume", repo_path(run_dir)]
    else:
        cmd = [
            PY,
            "-m",
            "haco_jax.cli",
            "train",
            "--run.name",
            name,
            "--run.run_root",
            repo_path(os.path.join(root, "runs")),
            "--run.seed",
            str(seed),
            "--run.total_steps",
            str(steps),
            *eval_flags,
            *flags,
        ]
    summary = os.path.join(run_dir, "summary.json")
    return make_job(name, cmd, summary, run_dir + ".log", after=after, run_dir=repo_path(run_dir))


def haco_job(
    root: str, variant: str, seed: int, steps: int, flags: Sequence[str] = (), final_eval_episodes: Optional[int] = None
) -> Job:
    """``haco train`` of one HACO variant and seed (run ``<variant>-s<seed>``)."""
    return train_job(root, f"{variant}-s{seed}", seed, steps, flags, final_eval_episodes)


def sac_job(
    root: str,
    seed: int,
    steps: int,
    report_at: Sequence[int],
    flags: Sequence[str] = (),
    final_eval_episodes: Optional[int] = None,
) -> Job:
    """``haco train --method sac-rs`` of one seed (run ``sac-s<seed>``): evaluated every 5K steps
    and on all test scenes at each ``report_at`` step."""
    sac_flags = [
        "--method",
        "sac-rs",
        "--run.eval_every",
        "5000",
        "--run.report_at",
        ",".join(str(s) for s in report_at),
        *flags,
    ]
    return train_job(root, f"sac-s{seed}", seed, steps, sac_flags, final_eval_episodes)


def demos_job(path: str, steps: int, log_dir: str) -> Job:
    cmd = [
        PY,
        os.path.join(REPO, "experiments", "collect_demos.py"),
        "--steps",
        str(steps),
        "--out",
        repo_path(path),
        "--no-progress",
    ]
    return make_job("demos", cmd, path, os.path.join(log_dir, "demos.log"))


def split_flags(text: Optional[str]) -> list:
    return shlex.split(text) if text else []


def seeds_from_args(count: int, start: int = 0) -> list:
    if count < 1:
        raise SystemExit("--seeds must be >= 1")
    return list(range(start, start + count))
