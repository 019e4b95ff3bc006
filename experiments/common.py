"""Shared pieces of the reproduction scripts (main.py, ablations.py, figures.py).

* the paper's reference numbers (Table 1, Table 2),
* run folders, summaries and mean ± std aggregation over seeds,
* markdown / JSON table writing,
* running the jobs (``run_jobs``: ``haco_jax.sweep`` on Ray when it is installed, else one after
  another; dependencies, skip-if-done, resume, one progress line per job),
* HACO / SAC-RS / BC command builders and the ``--tiny`` flag sets used by the smoke tests,
* the expert reference row and curve aggregation (mean ± std band on a common step grid).

Standard deviations are population std (``ddof=0``) over seeds; ``n`` is reported beside them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import sys
import time
import warnings
from typing import Callable, Iterable, Optional, Sequence

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # this checkout's haco_jax

from haco_jax.config import METHODS as LEARNER_METHODS  # noqa: E402
from haco_jax.sweep.trials import Trial, finished, resumable  # noqa: E402, F401 (finished: re-exported)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY = sys.executable


def repo_path(path: str) -> str:
    """``path`` relative to the repository (the jobs' working directory) when it lies inside it,
    so the run outputs that record it (``config.json``) name no machine's absolute paths."""
    full = os.path.abspath(path)
    return os.path.relpath(full, REPO) if full.startswith(REPO + os.sep) else full


DEFAULT_DEMOS = os.path.join("runs", "demos", "expert_36k.npz")


def section(method: str) -> str:
    """The ``haco train`` config section (its ``--<section>.*`` flags, its ``config.json`` key)
    of ``method``, e.g. ``"hg_dagger"`` for ``"hg-dagger"`` (:data:`haco_jax.config.METHODS`)."""
    return LEARNER_METHODS[method][0]


# ------------------------------------------------------------------------------ paper numbers
# Table 1 (mean, std); None = "-" in the paper. Training data usage in env steps.
PAPER_TABLE1 = {
    "Expert": {
        "train_violations": None,
        "env_steps": None,
        "takeover_steps": None,
        "test_return": (358.19, 86.00),
        "test_cost": (0.16, 0.61),
        "test_success": (0.98, None),
    },
    "SAC-RS": {
        "train_violations": (2760.0, 950.0),
        "env_steps": (1_000_000, None),
        "takeover_steps": None,
        "test_return": (386.77, 35.1),
        "test_cost": (0.73, 1.18),
        "test_success": (0.82, 0.18),
    },
    "BC": {
        "train_violations": None,
        "env_steps": (36_000, None),
        "takeover_steps": None,
        "test_return": (101.63, 16.06),
        "test_cost": (1.00, 0.45),
        "test_success": (0.01, 0.03),
    },
    "PPO-RS": {
        "train_violations": (24340.0, 3560.0),
        "env_steps": (1_000_000, None),
        "takeover_steps": None,
        "test_return": (335.39, 12.41),
        "test_cost": (3.41, 1.11),
        "test_success": (0.69, 0.08),
    },
    "SAC-Lag": {
        "train_violations": (1840.0, 490.0),
        "env_steps": (1_000_000, None),
        "takeover_steps": None,
        "test_return": (351.96, 101.88),
        "test_cost": (0.72, 0.49),
        "test_success": (0.73, 0.29),
    },
    "PPO-Lag": {
        "train_violations": (11640.0, 4160.0),
        "env_steps": (1_000_000, None),
        "takeover_steps": None,
        "test_return": (299.99, 49.46),
        "test_cost": (1.18, 0.83),
        "test_success": (0.51, 0.17),
    },
    "CPO": {
        "train_violations": (4360.0, 2220.0),
        "env_steps": (1_000_000, None),
        "takeover_steps": None,
        "test_return": (194.06, 108.86),
        "test_cost": (1.71, 1.02),
        "test_success": (0.21, 0.29),
    },
    "CQL": {
        "train_violations": None,
        "env_steps": (36_000, None),
        "takeover_steps": None,
        "test_return": (156.4, 31.94),
        "test_cost": (6.82, 5.1),
        "test_success": (0.11, 0.07),
    },
    "GAIL": {
        "train_violations": (3700.0, 2430.0),
        "env_steps": (36_000, None),
        "takeover_steps": None,
        "test_return": (136.08, 18.73),
        "test_cost": (4.42, 1.89),
        "test_success": (0.13, 0.03),
    },
    "HG-DAgger": {
        "train_violations": (38.35, None),
        "env_steps": (50_000, None),
        "takeover_steps": None,
        "test_return": (111.87, None),
        "test_cost": (2.38, None),
        "test_success": (0.04, None),
    },
    "IWR": {
        "train_violations": (77.38, None),
        "env_steps": (50_000, None),
        "takeover_steps": None,
        "test_return": (299.78, None),
        "test_cost": (3.39, None),
        "test_success": (0.64, None),
    },
    "HACO": {
        "train_violations": (30.14, 11.36),
        "env_steps": (30_000, None),
        "takeover_steps": (8316, 497.90),
        "test_return": (349.25, 11.45),
        "test_cost": (0.79, 0.31),
        "test_success": (0.83, 0.04),
    },
}
# Table 2 (single numbers except the HACO row).
PAPER_TABLE2 = {
    "rare-long": {"test_return": (220.03, None), "test_cost": (0.867, None), "test_success": (0.397, None)},
    "constant-cost": {"test_return": (23.23, None), "test_cost": (0.42, None), "test_success": (0.00, None)},
    "no-int-q": {"test_return": (84.77, None), "test_cost": (1.07, None), "test_success": (0.00, None)},
    "haco": PAPER_TABLE1["HACO"],
}

# (key, header, dotted path into summary.json, format)
TABLE1_COLUMNS = (
    ("train_violations", "Total training safety violations", "total_safety_violations", ".2f"),
    ("env_steps", "Training data usage (env steps)", "env_steps", ",.0f"),
    ("takeover_steps", "Human takeover steps", "takeover_steps", ",.0f"),
    ("test_return", "Test return", "test.mean_return", ".2f"),
    ("test_cost", "Test safety violation", "test.mean_cost", ".2f"),
    ("test_success", "Test success rate", "test.success_rate", ".2f"),
    ("test_safe_success", "Test safe success rate", "test.safe_success_rate", ".2f"),
    ("wall_min", "Wall-clock per run (min)", "wall_min", ".1f"),
)
TABLE2_COLUMNS = tuple(
    c for c in TABLE1_COLUMNS if c[0] in ("test_return", "test_cost", "test_success", "test_safe_success")
)


# ------------------------------------------------------------------------------ summaries
def read_json(path: str) -> Optional[dict]:
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def load_summary(run_dir: str) -> Optional[dict]:
    """``summary.json`` of a finished (not interrupted) run, else None; with ``wall_min``, its
    ``wall_s`` in minutes (the whole run's: a report view at an earlier step has none)."""
    s = read_json(os.path.join(run_dir, "summary.json"))
    if s is None or s.get("interrupted"):
        return None
    return {**s, "wall_min": s["wall_s"] / 60.0} if isinstance(s.get("wall_s"), (int, float)) else s


def get_path(d: Optional[dict], dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def sac_report_view(summary: dict, step: Optional[int]) -> Optional[dict]:
    """A SAC-RS summary seen at report step ``step`` (None: the end of training)."""
    if step is None:
        return summary
    rep = (summary.get("reports") or {}).get(str(step))
    if rep is None:
        return None
    return {**rep, "takeover_steps": 0, "env_steps": rep["env_steps"]}


def mean_std(values: Iterable) -> dict:
    """``{"mean", "std", "n", "values"}`` over the non-None values (population std)."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {"mean": None, "std": None, "n": 0, "values": []}
    arr = np.asarray(vals)
    return {"mean": float(arr.mean()), "std": float(arr.std()), "n": len(vals), "values": vals}


def aggregate(summaries: Sequence[dict], columns=TABLE1_COLUMNS) -> dict:
    """Per column mean ± std over a list of summaries."""
    return {key: mean_std(get_path(s, path) for s in summaries) for key, _, path, _ in columns}


def format_cell(stat, fmt: str) -> str:
    """``mean ± std`` (``-`` when missing). ``stat`` is a mean_std dict or a (mean, std) pair."""
    if stat is None:
        return "-"
    if isinstance(stat, dict):
        mean, std, n = stat["mean"], stat["std"], stat["n"]
    else:
        (mean, std), n = stat, 0
    if mean is None:
        return "-"
    text = format(mean, fmt)
    if std is not None and (n != 1):
        text += f" ± {format(std, fmt)}"
    return text


@dataclasses.dataclass
class Row:
    method: str
    source: str  # "ours" or "paper"
    stats: dict  # key -> mean_std dict (ours) or (mean, std) / None (paper)
    n: int = 0
    note: str = ""


def markdown_table(rows: Sequence[Row], columns=TABLE1_COLUMNS, title: str = "") -> str:
    headers = ["Method", "Source", "Seeds"] + [c[1] for c in columns]
    lines = [f"## {title}", ""] if title else []
    lines += ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for r in rows:
        cells = [r.method + (f" ({r.note})" if r.note else ""), r.source, str(r.n) if r.source == "ours" else "-"]
        cells += [format_cell(r.stats.get(key), fmt) for key, _, _, fmt in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table(out_dir: str, rows: Sequence[Row], columns, title: str, footer: str = "") -> str:
    """Write ``table.md`` and ``table.json`` into ``out_dir``; returns the markdown."""
    os.makedirs(out_dir, exist_ok=True)
    md = markdown_table(rows, columns, title)
    if footer:
        md += "\n" + footer.rstrip() + "\n"
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write(md)
    payload = {
        "title": title,
        "columns": [{"key": k, "header": h, "summary_path": p} for k, h, p, _ in columns],
        "rows": [
            {
                "method": r.method,
                "source": r.source,
                "n": r.n,
                "note": r.note,
                "stats": {
                    k: (v if isinstance(v, dict) or v is None else {"mean": v[0], "std": v[1]})
                    for k, v in r.stats.items()
                },
            }
            for r in rows
        ],
    }
    with open(os.path.join(out_dir, "table.json"), "w") as f:
        json.dump(payload, f, indent=2)
    return md


def paper_row(method: str, table: dict, label: Optional[str] = None) -> Row:
    return Row(label or method, "paper", dict(table[method]))


# ------------------------------------------------------------------------------ jobs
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


# ------------------------------------------------------------------------------ commands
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
}  # fmt: skip
TINY_BC = ["--bc.hidden_sizes", "16,16", "--eval-episodes", "2", "--no-progress"]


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


def bc_job(
    root: str,
    seed: int,
    demos: str,
    steps: int,
    flags: Sequence[str] = (),
    eval_episodes: Optional[int] = None,
    after: tuple = (),
) -> Job:
    run_dir = os.path.join(root, "runs", f"bc-s{seed}")
    eval_flags = [] if eval_episodes is None else ["--eval-episodes", str(eval_episodes)]
    cmd = [
        PY,
        "-m",
        "haco_jax.baselines.bc",
        "--demos",
        repo_path(demos),
        "--out",
        repo_path(run_dir),
        "--seed",
        str(seed),
        "--bc.steps",
        str(steps),
        *eval_flags,
        *flags,
    ]
    return make_job(f"bc-s{seed}", cmd, os.path.join(run_dir, "summary.json"), run_dir + ".log", after)


def split_flags(text: Optional[str]) -> list:
    return shlex.split(text) if text else []


COMMANDS_HEADER = """# Commands that produced this folder

One entry per invocation of the experiment script (UTC; from the repository root, with
`SDL_VIDEODRIVER=offscreen JAX_PLATFORMS=cpu`), followed by what it did with each run it
manages: `ran` (finished here), `skipped` (its output already existed), `failed`/`blocked`.
New invocations are appended, so the file is the history of the folder.
"""


def _display_cmd(cmd: Sequence[str]) -> str:
    return shlex.join(
        [os.path.relpath(c, REPO) if isinstance(c, str) and c.startswith(REPO + os.sep) else c for c in cmd]
    )


def log_invocation(
    path: str,
    script: str,
    argv: Optional[Sequence[str]],
    jobs: Sequence[Job],
    status: Optional[dict] = None,
    notes: Sequence[str] = (),
) -> None:
    """Append one invocation of ``script`` (its arguments, and each job's command with its
    ``run_jobs`` status; ``status=None`` for ``--table-only``) to the ``commands.md`` at ``path``,
    creating it with :data:`COMMANDS_HEADER`."""
    args = list(argv if argv is not None else sys.argv[1:])
    new = not os.path.exists(path)
    with open(path, "a") as f:
        if new:
            f.write(COMMANDS_HEADER)
        f.write(
            f"\n## {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC\n\n```bash\n"
            f"{shlex.join(['python', script, *args])}\n```\n\n"
        )
        for note in notes:
            f.write(f"- {note}\n")
        if status is None:
            f.write("- table only: no runs started\n")
            return
        for job in jobs:
            state = status.get(job.name, "not started")
            f.write(f"- {'ran' if state == 'ok' else state}: `{_display_cmd(job.cmd)}`\n")


def run_and_log(
    jobs: Sequence[Job],
    args,
    out: str,
    script: str,
    argv: Optional[Sequence[str]],
    table_only: bool,
    notes: Sequence[str] = (),
) -> Optional[dict]:
    """Run ``jobs`` (unless ``table_only``), report the ones that did not finish on stderr, and
    append the invocation to ``<out>/commands.md``. ``args``: the script's :func:`add_runner_args`
    options. Returns the ``run_jobs`` status, or None."""
    status = None
    if not table_only:
        executor = make_executor(args) if any(not j.done() for j in jobs) else None  # no Ray for nothing
        try:
            status = run_jobs(jobs, executor)
        finally:
            if executor is not None:
                executor.close()
        failed = {k: v for k, v in status.items() if v not in ("ok", "skipped")}
        if failed:
            print(f"some runs did not finish: {failed}", file=sys.stderr)
    log_invocation(os.path.join(out, "commands.md"), script, argv, jobs, status, notes)
    return status


def seeds_from_args(count: int, start: int = 0) -> list:
    if count < 1:
        raise SystemExit("--seeds must be >= 1")
    return list(range(start, start + count))


# ------------------------------------------------------------------------------ expert row
def run_expert(out_dir: str, episodes: int = 50) -> dict:
    """The rule-based expert on test scenes (the same seeds ``evaluate`` uses); writes
    ``<out_dir>/summary.json``."""
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.evaluate import TEST_KEYS, evaluate
    from haco_jax.human.expert import ExpertDriver

    env = make_env(EnvConfig(split="test"))
    expert = ExpertDriver()
    start = time.perf_counter()
    result = evaluate(lambda obs: expert.act(env), env, episodes, on_reset=expert.reset)
    env.close()
    summary = {
        "method": "expert",
        "interrupted": False,
        "env_steps": None,
        "takeover_steps": None,
        "total_safety_violations": None,
        "test": {k: result[k] for k in TEST_KEYS},
        "episodes": episodes,
        "wall_s": time.perf_counter() - start,
    }
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    return summary


# ------------------------------------------------------------------------------ curves
def band(curves: Sequence[tuple], grid: Optional[np.ndarray] = None, points: int = 200):
    """Mean and std over seeds of curves ``[(x, y), ...]`` interpolated onto a common grid
    (each curve only inside its own x range). Returns ``(grid, mean, std, count)``."""
    curves = [(np.asarray(x, float), np.asarray(y, float)) for x, y in curves if len(x)]
    if not curves:
        return np.array([]), np.array([]), np.array([]), np.array([])
    if grid is None:
        lo = min(x.min() for x, _ in curves)
        hi = max(x.max() for x, _ in curves)
        grid = np.linspace(lo, hi, points)
    stack = np.full((len(curves), len(grid)), np.nan)
    for i, (x, y) in enumerate(curves):
        order = np.argsort(x, kind="stable")
        x, y = x[order], y[order]
        inside = (grid >= x[0]) & (grid <= x[-1])
        stack[i, inside] = np.interp(grid[inside], x, y)
    count = np.sum(~np.isnan(stack), axis=0)
    with warnings.catch_warnings():  # all-nan columns (no seed reaches that step)
        warnings.simplefilter("ignore", category=RuntimeWarning)
        mean = np.nanmean(stack, axis=0)
        std = np.nanstd(stack, axis=0)
    return grid, mean, std, count


def seed_dirs(root: str, prefix: str) -> list:
    """Run folders ``<root>/runs/<prefix>-s<k>`` that exist, sorted by seed."""
    runs = os.path.join(root, "runs")
    if not os.path.isdir(runs):
        return []
    out = []
    for name in os.listdir(runs):
        if (
            name.startswith(prefix + "-s")
            and name[len(prefix) + 2 :].isdigit()
            and os.path.isdir(os.path.join(runs, name))
        ):
            out.append((int(name[len(prefix) + 2 :]), os.path.join(runs, name)))
    return [d for _, d in sorted(out)]
