"""One trial of a sweep: a subprocess with an output it is done by, and the skip / resume rules.

These rules are the one place for every runner (``haco sweep`` and ``experiments/*.py``):

* a trial is **finished** when its ``done_path`` exists and, when that is a run's
  ``summary.json``, the run was not interrupted (an interrupted run writes its summary too);
* a ``haco train`` trial whose run folder holds a ``metrics.csv`` but is not finished is
  **resumed** (``haco train --resume RUN_DIR``); otherwise it starts fresh. The command is chosen
  when the trial starts (:meth:`Trial.command`), so a retry after a dead worker resumes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Optional, Sequence


def finished(done_path: str) -> bool:
    """``done_path`` exists and, when it is a run's ``summary.json``, the run was not
    interrupted (an interrupted run, e.g. stopped by SIGTERM, writes its summary too and is resumed)."""
    if not os.path.exists(done_path):
        return False
    if os.path.basename(done_path) != "summary.json":
        return True
    try:
        with open(done_path) as f:
            return not json.load(f).get("interrupted", False)
    except (OSError, ValueError):
        return False


def resumable(run_dir: str) -> bool:
    """``run_dir`` holds a started ``haco train`` run (its ``metrics.csv``) that did not finish."""
    return os.path.exists(os.path.join(run_dir, "metrics.csv")) and not finished(os.path.join(run_dir, "summary.json"))


@dataclasses.dataclass
class Trial:
    """One subprocess of a sweep.

    Attributes:
        name: unique within the sweep (the run name for ``haco train`` trials).
        cmd: the command of a fresh start (argv list).
        done_path: the trial is done when :func:`finished` of it holds.
        log_path: the subprocess's stdout + stderr are appended here; ``<log stem>.trial.json``
            beside it records the worker and child pids of the current attempt.
        after: names of trials that must finish (ok or skipped) first.
        run_dir: the ``haco train`` run folder (None for other commands): resume, progress, lock.
        total_steps: env steps of the run (progress lines), when known.
        cwd: working directory of the subprocess; every relative path here (``cmd``, ``done_path``,
            ``log_path``, ``run_dir``) is relative to it (a Ray worker runs elsewhere).
    """

    name: str
    cmd: list
    done_path: str
    log_path: str
    after: tuple = ()
    run_dir: Optional[str] = None
    total_steps: Optional[int] = None
    cwd: Optional[str] = None

    def done(self) -> bool:
        return finished(self._path(self.done_path))

    def command(self) -> list:
        """The command to run now: ``--resume`` of an interrupted run, else :attr:`cmd`."""
        if self.run_dir is not None and resumable(self._path(self.run_dir)):
            return [self.cmd[0], "-m", "haco_jax.cli", "train", "--resume", self.run_dir]
        return list(self.cmd)

    @property
    def info_path(self) -> str:
        """``<log stem>.trial.json``: ``{"worker_pid", "child_pid", "host", "started", "niceness"}``."""
        return os.path.splitext(self._path(self.log_path))[0] + ".trial.json"

    def _path(self, path: str) -> str:
        return path if os.path.isabs(path) or self.cwd is None else os.path.join(self.cwd, path)

    def path(self, path: str) -> str:
        """``path`` (one of this trial's) resolved against :attr:`cwd`."""
        return self._path(path)


def train_trial(
    name: str, run_root: str, seed: int, flags: Sequence[str] = (), total_steps: Optional[int] = None, cwd=None
) -> Trial:
    """``haco train --run.name NAME --run.run_root ROOT --run.seed S <flags>`` (run folder
    ``<ROOT>/<NAME>``, log ``<ROOT>/<NAME>.log``)."""
    run_dir = os.path.join(run_root, name)
    cmd = [sys.executable, "-m", "haco_jax.cli", "train", "--run.name", name, "--run.run_root", run_root]
    cmd += ["--run.seed", str(seed), *flags]
    return Trial(name, cmd, os.path.join(run_dir, "summary.json"), run_dir + ".log", (), run_dir, total_steps, cwd)


def steps_done(run_dir: str) -> Optional[int]:
    """Env steps at the last finished episode of a run (the last ``metrics.csv`` row), or None."""
    path = os.path.join(run_dir, "metrics.csv")
    try:
        with open(path, "rb") as f:
            header = f.readline().decode().strip().split(",")
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 4096))
            lines = f.read().decode(errors="replace").strip().splitlines()
    except OSError:
        return None
    if "env_steps" not in header or len(lines) < 1:
        return None
    last = lines[-1].split(",")
    if last == header or len(last) != len(header):
        return None
    try:
        return int(float(last[header.index("env_steps")]))
    except ValueError:
        return None
