"""``commands.md``: the history of a results folder, one entry per script invocation with each
job's command and status (:func:`run_and_log` runs the jobs and appends it)."""

from __future__ import annotations

import os
import shlex
import sys
import time
from typing import Optional, Sequence

from experiments.common.jobs import Job, make_executor, run_jobs
from experiments.common.paths import REPO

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
