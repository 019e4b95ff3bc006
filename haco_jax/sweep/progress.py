"""One progress line per trial event (started, every ``every_pct`` % of its env steps, finished),
read from the trial's own files: ``<log stem>.trial.json`` (the attempt) and the run's
``metrics.csv`` (env steps at the last finished episode) and ``config.json`` (total steps)."""

from __future__ import annotations

import json
import os
import time
from typing import Callable, Optional

from haco_jax.sweep.trials import Trial, steps_done


def duration(seconds: Optional[float]) -> str:
    """``1h02m``, ``3m05s``, ``12s``; ``?`` when unknown."""
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    s = int(round(max(seconds, 0.0)))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def stamp() -> str:
    return time.strftime("%H:%M:%S")


class TrialProgress:
    """Watches one submitted trial; :meth:`poll` echoes its new event lines."""

    def __init__(self, trial: Trial, echo: Callable[[str], None] = print, every_pct: int = 10):
        self.trial, self.echo, self.every = trial, echo, max(1, int(every_pct))
        self.submitted = time.time()
        self.attempt_started: Optional[float] = None
        self.first_started: Optional[float] = None
        self.attempts = 0
        self.first: Optional[tuple] = None  # (time, steps) when this attempt's progress was first seen
        self.bucket = 0  # lines from the first full band (10%) on
        self.total = trial.total_steps

    def _info(self) -> Optional[dict]:
        try:
            with open(self.trial.info_path) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None

    def _total(self) -> Optional[int]:
        if self.total is None and self.trial.run_dir is not None:
            try:
                with open(os.path.join(self.trial.path(self.trial.run_dir), "config.json")) as f:
                    self.total = int(json.load(f)["run"]["total_steps"])
            except (OSError, ValueError, KeyError, TypeError):
                return None
        return self.total

    def poll(self) -> None:
        info = self._info()
        if info is not None and info.get("started", 0) >= self.submitted - 1.0:
            if info["started"] != self.attempt_started:
                self.attempt_started = info["started"]
                if self.first_started is None:
                    self.first_started = info["started"]
                self.attempts += 1
                again = "" if self.attempts == 1 else f" again (attempt {self.attempts}, resuming)"
                where = f"pid {info.get('child_pid')} on {info.get('host')}"
                self.echo(f"[{stamp()}] {self.trial.name}: started{again} ({where})")
                self.first = None
        if self.attempt_started is None or self.trial.run_dir is None:
            return
        steps, total = steps_done(self.trial.path(self.trial.run_dir)), self._total()
        if steps is None or not total:
            return
        now = time.time()
        if self.first is None:  # a fresh start counts from 0 steps; a resume from its first reading
            self.first = (now, steps) if self._resumed() else (self.attempt_started, 0)
        bucket = min(100, steps * 100 // total) // self.every
        if bucket <= self.bucket:
            return
        self.bucket = bucket
        t0, s0 = self.first
        rate = (steps - s0) / max(now - t0, 1e-9)
        eta = (total - steps) / rate if rate > 0 else None
        self.echo(
            f"[{stamp()}] {self.trial.name}: {steps:,}/{total:,} env steps ({100 * steps // total}%), "
            f"elapsed {duration(now - self.began)}, ETA {duration(eta)}"
        )

    @property
    def began(self) -> float:
        return self.first_started if self.first_started is not None else self.submitted

    def _resumed(self) -> bool:
        """Whether the current attempt's command (the last ``$ ...`` line of the log) resumes."""
        last = ""
        try:
            with open(self.trial.path(self.trial.log_path), errors="replace") as f:
                for line in f:
                    if line.startswith("$ "):
                        last = line
        except OSError:
            pass
        return "--resume" in last

    def finished(self, state: str) -> None:
        steps = None
        if self.trial.run_dir is not None:
            run_dir = self.trial.path(self.trial.run_dir)
            try:
                with open(os.path.join(run_dir, "summary.json")) as f:
                    steps = int(json.load(f)["env_steps"])
            except (OSError, ValueError, KeyError, TypeError):
                steps = steps_done(run_dir)
        at = f" at {steps:,} env steps" if steps is not None else ""
        self.echo(f"[{stamp()}] {self.trial.name}: {state}{at} in {duration(time.time() - self.began)}")
