"""Run a list of :class:`~haco_jax.sweep.trials.Trial` with dependencies: on Ray, or one after another.

:func:`run_trials` is the driver: it skips finished trials, submits a trial once the trials it
waits for (``after``) finished (``ok`` / ``skipped``; a failed one blocks it), prints one progress
line per trial event (:mod:`haco_jax.sweep.progress`) and returns each trial's state.

* :class:`RayExecutor`: each trial is a Ray task (``num_cpus`` = CPUs per trial, ``max_retries``
  for dead workers, retried also when the trial was interrupted). Without an address it starts a
  local Ray (``ray.init`` with this machine's cores, or ``num_cpus``; its workers at niceness 0,
  not Ray's 15, unless ``RAY_worker_niceness`` is set); with one it joins that cluster. The run
  root must be the same path on every node (a shared file system).
* :class:`SequentialExecutor`: the same trials one at a time in this process (no Ray).
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
import sys
import threading
import warnings
from typing import Callable, Optional, Sequence

from haco_jax.sweep.progress import TrialProgress, stamp
from haco_jax.sweep.trials import Trial
from haco_jax.sweep.worker import run_trial

OK_STATES = ("ok", "skipped")
#: Ray's variable for its workers' niceness (its default: 15); a local Ray started here sets it to 0.
WORKER_NICENESS_ENV = "RAY_worker_niceness"


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


class SequentialExecutor:
    """Trials one at a time, in a thread of this process."""

    name = "sequential"

    def __init__(self):
        self._pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="trial")

    def submit(self, trial: Trial) -> cf.Future:
        return self._pool.submit(run_trial, trial)

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class RayExecutor:
    """Trials as Ray tasks on a local Ray (started here, stopped by :meth:`close`) or a cluster."""

    name = "ray"

    def __init__(
        self,
        address: Optional[str] = None,
        num_cpus: Optional[int] = None,
        cpus_per_trial: float = 1.0,
        max_retries: int = 3,
        quiet: bool = False,
    ):
        import ray

        from haco_jax.sweep.worker import TrialInterrupted

        self.started = not ray.is_initialized()
        # ray.init installs its own SIGTERM / SIGINT handlers in this (driver) process; close()
        # puts the caller's back, so a program that ran a sweep still saves on SIGTERM as before.
        self._handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
        self._set_niceness = False  # whether this executor put RAY_worker_niceness into os.environ
        if self.started:
            # Workers import this checkout's haco_jax (the driver's), not another install of it.
            root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
            path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
            runtime_env = {"env_vars": {"PYTHONPATH": path}}
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            if address:
                ray.init(address=address, runtime_env=runtime_env, log_to_driver=not quiet)
            else:
                # Ray starts its workers at niceness 15, so on a busy machine (another run, a test
                # runner) a local sweep's trials get a fraction of a core. Our trials are the work:
                # they run at the driver's priority unless RAY_worker_niceness says otherwise
                # (read when Ray starts; close() takes it out of this process's environment again).
                self._set_niceness = WORKER_NICENESS_ENV not in os.environ
                os.environ.setdefault(WORKER_NICENESS_ENV, "0")
                ray.init(num_cpus=num_cpus, include_dashboard=False, runtime_env=runtime_env, log_to_driver=not quiet)
        self.cpus = ray.cluster_resources().get("CPU")
        self._task = ray.remote(run_trial).options(
            num_cpus=cpus_per_trial, max_retries=max_retries, retry_exceptions=[TrialInterrupted]
        )

    def submit(self, trial: Trial) -> cf.Future:
        return self._task.remote(trial).future()

    def close(self) -> None:
        if self.started:
            import ray

            ray.shutdown()
        if self._set_niceness:
            os.environ.pop(WORKER_NICENESS_ENV, None)
            self._set_niceness = False
        if threading.current_thread() is threading.main_thread():
            for sig, handler in self._handlers.items():
                if handler is not None:
                    signal.signal(sig, handler)


def describe_error(err: BaseException) -> str:
    """One line for a trial's exception (a Ray task error shows its cause)."""
    from haco_jax.sweep.worker import TrialFailed, TrialInterrupted

    cause = getattr(err, "cause", None) or err
    if isinstance(cause, TrialInterrupted):
        return str(cause)
    if isinstance(cause, TrialFailed):
        return f"failed ({cause})"
    text = str(cause).strip().splitlines()
    return f"failed ({type(cause).__name__}: {text[-1] if text else ''})"


def run_trials(
    trials: Sequence[Trial],
    executor,
    echo: Callable[[str], None] = print,
    poll_s: float = 2.0,
    every_pct: int = 10,
) -> dict:
    """Run the not-yet-done ``trials`` on ``executor``, respecting ``after``.

    Returns ``{name: "skipped" | "ok" | "failed (...)" | "blocked"}``.
    """
    names = {t.name for t in trials}
    if len(names) != len(trials):
        raise ValueError("trial names must be unique")
    status = {t.name: "skipped" for t in trials if t.done()}
    pending = [t for t in trials if t.name not in status]
    running: dict = {}
    try:
        while pending or running:
            for trial in list(pending):
                deps = [status.get(a) for a in trial.after]
                if any(a not in names for a in trial.after) or any(d is not None and d not in OK_STATES for d in deps):
                    status[trial.name] = "blocked"
                    pending.remove(trial)
                    echo(f"[{stamp()}] {trial.name}: blocked (waits for {', '.join(trial.after)})")
                    continue
                if any(d is None for d in deps):
                    continue
                running[executor.submit(trial)] = (trial, TrialProgress(trial, echo, every_pct))
                pending.remove(trial)
            if not running:
                continue
            done, _ = cf.wait(list(running), timeout=poll_s, return_when=cf.FIRST_COMPLETED)
            for _trial, progress in running.values():
                progress.poll()
            for fut in done:
                trial, progress = running.pop(fut)
                err = fut.exception()
                state = "ok" if err is None else describe_error(err)
                if err is None and fut.result().get("skipped"):
                    state = "skipped"
                status[trial.name] = state
                progress.finished(state)
    except KeyboardInterrupt:
        print("sweep interrupted: running trials save their state; rerun to resume", file=sys.stderr, flush=True)
        raise
    return status
