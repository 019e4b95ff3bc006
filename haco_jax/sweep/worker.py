"""What runs one trial, in a Ray worker or in the sequential fallback: :func:`run_trial`.

The trial is a subprocess (``haco train``, a demo collector, BC) started with
``PR_SET_PDEATHSIG = SIGTERM`` on Linux: when the worker that started it dies (killed, its node
shut down) the subprocess gets SIGTERM, which ``haco train`` turns into a saved interruption
(checkpoint + ``summary.json`` with ``interrupted``, exit status 143: :mod:`haco_jax.exit_codes`),
so no orphan keeps writing the folder.
Ray retries the task (``max_retries``) and the retry resumes the run (:meth:`Trial.command`).

Before it starts, a retry waits for the run folder's lock (:mod:`haco_jax.runs.lock`): a live
writer (the old subprocess still saving) is waited for, never overridden; a lock whose process is
gone is taken over by ``haco train`` itself (same host). A lock of another host can only be
judged by Ray: when that host is no live Ray node, the lock is removed with a warning line.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from typing import Callable, Optional

from haco_jax.exit_codes import is_interrupted
from haco_jax.sweep.trials import Trial

PR_SET_PDEATHSIG = 1
LOCK_WAIT_S = 300.0


class TrialInterrupted(RuntimeError):
    """The trial's subprocess was killed by a signal or saved an interruption: retry it (resume)."""


class TrialFailed(RuntimeError):
    """The trial's subprocess failed (a non-zero exit, or it exited without its output): not retried."""


def _die_with_parent(parent: int) -> Callable[[], None]:
    def preexec() -> None:
        if sys.platform.startswith("linux"):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before prctl: behave as if signalled
            os.kill(os.getpid(), signal.SIGTERM)

    return preexec


def wait_for_lock(
    run_dir: str, timeout_s: float = LOCK_WAIT_S, dead_hosts: Optional[Callable[[], set]] = None, poll_s: float = 0.5
) -> None:
    """Return once no other live process holds ``run_dir``'s lock; :class:`TrialFailed` after
    ``timeout_s``. ``dead_hosts()``: hostnames known to be gone (Ray's dead nodes), whose locks
    are removed."""
    from haco_jax.runs.lock import LOCK_NAME, held_by_other

    deadline = time.monotonic() + timeout_s
    while True:
        info = held_by_other(run_dir)
        if info is None:
            return
        host = info.get("host")
        if host != socket.gethostname() and dead_hosts is not None and host in dead_hosts():
            print(f"warning: removing the lock of dead node {host} in {run_dir}", file=sys.stderr, flush=True)
            try:
                os.unlink(os.path.join(run_dir, LOCK_NAME))
            except FileNotFoundError:
                pass
            continue
        if time.monotonic() > deadline:
            raise TrialFailed(f"{run_dir} is still in use by pid {info.get('pid')} on host {host}")
        time.sleep(poll_s)


def ray_dead_hosts() -> set:
    """Hostnames of the Ray nodes that are dead and of no live node (empty outside Ray)."""
    try:
        import ray

        nodes = ray.nodes() if ray.is_initialized() else []
    except Exception:
        return set()
    alive = {n.get("NodeManagerHostname") for n in nodes if n.get("Alive")}
    return {n.get("NodeManagerHostname") for n in nodes if not n.get("Alive")} - alive


def run_trial(trial: Trial, env: Optional[dict] = None) -> dict:
    """Run ``trial`` once (resuming it when interrupted). Returns ``{"name", "rc", "wall_s"}``;
    raises :class:`TrialInterrupted` (retry) or :class:`TrialFailed` (do not)."""
    if trial.done():
        return {"name": trial.name, "rc": 0, "wall_s": 0.0, "skipped": True}
    cwd = trial.cwd or os.getcwd()
    if trial.run_dir is not None:
        wait_for_lock(trial.path(trial.run_dir), dead_hosts=ray_dead_hosts)
    cmd = trial.command()
    log_path = trial.path(trial.log_path)
    os.makedirs(os.path.dirname(os.path.abspath(log_path)), exist_ok=True)
    child_env = {**os.environ, **(env or {})}
    for key, value in (("SDL_VIDEODRIVER", "offscreen"), ("SDL_AUDIODRIVER", "dummy")):
        child_env.setdefault(key, value)
    start = time.time()
    with open(log_path, "a") as log:
        log.write(f"$ {' '.join(cmd)}\n")
        log.flush()
        with warnings.catch_warnings():  # JAX's fork warning: the child only calls prctl before exec
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            die = _die_with_parent(os.getpid())
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=cwd, env=child_env, preexec_fn=die)
        info = {
            "worker_pid": os.getpid(),
            "child_pid": proc.pid,
            "host": socket.gethostname(),
            "started": start,
            "niceness": os.nice(0) if hasattr(os, "nice") else None,  # POSIX only
        }
        tmp = trial.info_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(info, f)
        os.replace(tmp, trial.info_path)
        try:
            rc = proc.wait()
        except BaseException:  # the worker is being stopped: let the trial save, then go
            proc.terminate()
            proc.wait()
            raise
    wall = time.time() - start
    if rc < 0 or is_interrupted(rc) or (rc == 0 and trial.run_dir is not None and not trial.done()):
        raise TrialInterrupted(f"interrupted (rc {rc}; a retry or a rerun resumes it)")
    if rc != 0 or not trial.done():
        raise TrialFailed(f"rc {rc}, see {trial.log_path}")
    return {"name": trial.name, "rc": rc, "wall_s": wall}
