"""Shared pieces of the reproduction scripts (main.py, ablations.py, figures.py and the probes), imported as
``common``: this module is their facade, the pieces live by job:

* :mod:`common_paths`: ``sys.path`` for this checkout's ``haco_jax``, the repository root, the
  default demonstrations, a method's config section;
* :mod:`common_paper`: the paper's reference numbers (Table 1, Table 2);
* :mod:`common_tables`: run folders' summaries, mean ± std aggregation over seeds, markdown /
  JSON table writing;
* :mod:`common_jobs`: running the jobs (``run_jobs``: ``haco_jax.sweep`` on Ray when it is
  installed, else one after another; dependencies, skip-if-done, resume, one progress line per
  job), the HACO / SAC-RS / BC / train command builders and the ``--tiny`` flag sets used by the
  smoke tests;
* :mod:`common_log`: each results folder's ``commands.md``;
* here: the expert reference row and curve aggregation (mean ± std band on a common step grid).

Standard deviations are population std (``ddof=0``) over seeds; ``n`` is reported beside them.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from typing import Optional, Sequence

import numpy as np
from common_jobs import (  # noqa: E402, F401
    TINY_DEMO_LEARNERS,
    TINY_HACO,
    TINY_IL,
    TINY_NO_HUMAN,
    TINY_ON_POLICY,
    TINY_RUN,
    TINY_SAC,
    Job,
    add_runner_args,
    demos_job,
    haco_job,
    haco_run_dir,
    make_executor,
    make_job,
    run_jobs,
    sac_job,
    seeds_from_args,
    split_flags,
    train_job,
)
from common_log import (  # noqa: E402, F401
    COMMANDS_HEADER,
    log_invocation,
    run_and_log,
)
from common_paper import (  # noqa: E402, F401
    PAPER_TABLE1,
    PAPER_TABLE2,
)
from common_paths import (  # noqa: E402, F401
    DEFAULT_DEMOS,
    PY,
    REPO,
    repo_path,
    section,
)
from common_tables import (  # noqa: E402, F401
    TABLE1_COLUMNS,
    TABLE2_COLUMNS,
    Row,
    aggregate,
    format_cell,
    get_path,
    load_summary,
    markdown_table,
    mean_std,
    paper_row,
    read_json,
    sac_report_view,
    write_probe_report,
    write_table,
)


# ------------------------------------------------------------------------------ expert row
def run_expert(out_dir: str, episodes: int = 50) -> dict:
    """The rule-based expert on test scenes (the same seeds ``evaluate`` uses); writes
    ``<out_dir>/summary.json``."""
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.evaluation.rollout import TEST_KEYS, evaluate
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
