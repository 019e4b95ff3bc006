"""The one training loop (docs/design.md §2): policy -> human gate -> env.step -> cost -> buffer -> update.

:class:`Trainer` drives one run of any learner (:mod:`haco_jax.learners`: HACO, SAC-RS,
HG-DAgger, IWR, PPO-RS, PPO-Lag, SAC-Lag; CQL offline, :mod:`haco_jax.training.offline`) with any gate
(:mod:`haco_jax.human`; ``NullGate`` when the agent drives alone) and owns its run folder
(:mod:`haco_jax.runs.folder`).

Simulated mode (default; single-threaded and deterministic): after ``learning_starts`` env
steps, ``updates_per_step`` updates per env step, in blocks of ``update_block`` (``K``), so the
policy acts with parameters at most ``K - 1`` env steps old (:mod:`haco_jax.training.schedule`;
on-policy learners update once every rollout on exactly its rows). Its driver (progress bar,
signals, finish) is :mod:`haco_jax.training.drive`; one env step through the gate,
:mod:`haco_jax.training.episode`; the run's default env and gate, :mod:`haco_jax.training.setup`.

The trainer owns its carry (``Trainer.carry``, a :class:`~haco_jax.training.loop_state.Carry`:
counters, the policy's key, the observation, the episode's start, the last update metrics,
wall-clock); :meth:`Trainer.state_dict` / :meth:`Trainer.load_state_dict` give and take the
:class:`~haco_jax.training.loop_state.LoopState` a checkpoint holds. The modules around the loop
take what they use; only this module assigns the trainer's fields (the real-time learner thread
hands its updates back through :meth:`Trainer.receive_update`).
Resume (``Trainer(..., resume=True)``, :mod:`haco_jax.training.resume`) continues from the newest
intact checkpoint and reproduces exactly the metrics an uninterrupted run would have. Real-time mode
(``run.realtime``, a person at the keyboard / gamepad) is :mod:`haco_jax.training.realtime`. SIGTERM,
SIGHUP and Ctrl-C end a run like an interruption, at the end of a step: checkpoint, summary and
policy are saved (the exit status of each: :mod:`haco_jax.exit_codes`).
"""

from __future__ import annotations

import contextlib
import os
from typing import ContextManager, Optional

import numpy as np

from haco_jax.learners import make_learner
from haco_jax.runs.folder import RunDir
from haco_jax.runs.policy_file import save_run_files
from haco_jax.training import drive, episode, loop_state, offline, setup, tb_updates
from haco_jax.training import resume as resume_lib
from haco_jax.training.eval_log import EvalLog
from haco_jax.training.loop_state import Carry, Counters, LoopState, episode_seed, run_summary
from haco_jax.training.schedule import make_scheduler


class Trainer:
    """One training run (see the module docstring).

    Args:
        config: the full experiment config (``config.json`` is written from it).
        env, eval_env: gymnasium envs with ``Box(-1, 1, (A,))`` actions. Default: SafeDriving with
            ``config.env`` on the train / test split (:mod:`haco_jax.training.setup`).
        gate: a :class:`~haco_jax.human.gate.HumanGate`; default from ``config.gate``.
        learner: default :func:`haco_jax.learners.make_learner` of ``config``.
        run_dir: output folder (default ``<run.run_root>/<run.name>``).
        resume: continue from the newest intact checkpoint in ``run_dir``.
        window: a :class:`~haco_jax.human.display.DrivingWindow` (created on demand).
    """

    def __init__(
        self, config, env=None, eval_env=None, gate=None, run_dir=None, resume=False, window=None, learner=None
    ):
        self.config, run = config, config.run
        self.learner = learner or make_learner(config)
        self.metric_columns = list(loop_state.METRIC_COLUMNS) + list(self.learner.metric_keys)
        self.run_dir = RunDir(run_dir or os.path.join(run.run_root, run.name), self.metric_columns, resume)
        self.run_dir.lock()
        try:
            self.env, self.eval_env, self.gate = setup.parts(config, env, eval_env, gate)
            self.window = window
            self.obs_dim, self.act_dim = setup.dims(self.env)
            self.state = self.learner.create(self.obs_dim, self.act_dim, seed=run.seed)
            self.buffer = self.learner.initial_buffer(self.obs_dim, self.act_dim, run.total_steps)
            self.schedule = make_scheduler(self.learner, self.buffer, run.seed)
            self.evals = EvalLog(self.run_dir)
            self.carry = Carry.fresh(run.seed)
            self.interrupt_signal: Optional[int] = None  # the signal that ended run(), if one did
            if resume:  # writes nothing until the resume is accepted (opens TensorBoard then)
                self._resume()
            else:
                resume_lib.open_outputs(self.run_dir, config)
                self.state = self.learner.warm_start(self.state, run.seed)
                resume_lib.start_files(self.run_dir, config)
        except BaseException:
            self.run_dir.close()
            raise

    @property
    def counters(self) -> Counters:
        """The run's counters (``carry.counters``)."""
        return self.carry.counters

    # ------------------------------------------------------------------------------ one step
    def begin_episode(self) -> None:
        seed = episode_seed(self.config.run.seed, self.counters.episodes)
        self.carry.obs = episode.reset(self.env, self.gate, seed)
        self.counters.start_episode()
        self.carry.episode = resume_lib.episode_start(
            seed, self.buffer.total_added, self.counters, self.gate, self.config.run.realtime
        )

    def end_episode(self, info: dict) -> None:
        self.sync_update_metrics()
        row = {**self.counters.end_episode(info, self.wall_seconds()), **self.carry.last_update_metrics}
        self.run_dir.append_metrics(row)
        self.run_dir.scalars("train", row, self.counters.env_steps, skip=("episode", "env_steps"))

    def _update(self, step: int) -> int:
        """The update schedule after ``step``; returns the updates it ran."""
        self.state, done = self.schedule.after_step(self.state, step)
        self.counters.updates += done
        return done

    def train_after_step(self) -> None:
        before, every = self.counters.updates, self.config.run.tb_update_every
        if self._update(self.counters.env_steps):  # run.tb_update_every
            since = self.buffer.total_added - max(1, every // max(self.learner.updates_per_step, 1))
            tb_updates.log_updates(
                self.run_dir, every, before, self.counters, self.schedule.metrics,
                lambda: self.learner.diagnostics(self.state, self.buffer, since),
            )  # fmt: skip

    def update_tick(self) -> None:
        """One tick of the offline loop: the update schedule at the next tick (no env step), the
        metrics row and the evaluations and checkpoints it triggers."""
        run, step = self.config.run, self.progress_steps() + 1
        self._update(step)
        if step == run.total_steps or (run.eval_every and step % run.eval_every == 0):
            self.sync_update_metrics()
            offline.log_row(self.run_dir, self.counters, self.wall_seconds(), self.carry.last_update_metrics)
        self.periodic(step)

    def receive_update(self, state, metrics) -> None:
        """The real-time learner thread's one place to hand back an update (under its lock):
        the new state (the actor picks it up next frame), its metrics, one update more."""
        self.state = state  # atomic reference swap
        self.schedule.metrics = metrics
        self.counters.updates += 1

    def sync_update_metrics(self) -> None:
        self.carry.last_update_metrics = self.schedule.last_metrics() or self.carry.last_update_metrics

    # ------------------------------------------------------------------------------ running
    def wall_seconds(self) -> float:
        """Wall-clock seconds of the run, over all its sessions."""
        return self.carry.wall_seconds()

    def progress_steps(self) -> int:
        """What ``run.total_steps`` counts: env steps; offline, update ticks (updates done + owed)."""
        if self.learner.offline:
            return self.counters.updates + self.schedule.pending_updates
        return self.counters.env_steps

    def run(self, max_steps: Optional[int] = None) -> dict:
        """Train until ``run.total_steps`` env steps (gradient steps offline; or ``max_steps``
        more in this call, which then saves as an interruption would). Returns the run summary."""
        run, online = self.config.run, not self.learner.offline
        stop_at = run.total_steps if max_steps is None else min(run.total_steps, self.progress_steps() + max_steps)
        start = self.begin_episode if online and self.carry.obs is None else None
        if run.realtime and online:
            from haco_jax.training.realtime import BackgroundLearner, run_realtime

            bg = BackgroundLearner(self.schedule, self.counters, self.gate, lambda: self.state, self.receive_update)
            return run_realtime(
                run, stop_at, self.step_once, self.gate, self.counters, bg, self.render, self.finish, start
            )

        def more() -> bool:
            return self.progress_steps() < stop_at and not (online and self.gate.quit_requested)

        def finish(signum: Optional[int]) -> dict:
            return self.finish(signum is not None or self.progress_steps() < run.total_steps, signum)

        def postfix() -> dict:
            return drive.progress_postfix(self.counters, self.evals.last_success(), self.wall_seconds())

        tick, unit, shown = (self.step_once, "step", postfix) if online else (self.update_tick, "update", None)
        return drive.drive_to_end(run, tick, more, self.progress_steps, self.wall_seconds(), finish, unit, start, shown)

    def step_once(self, lock: Optional[ContextManager] = None) -> None:
        """One env step (policy, gate, env, buffer row: :func:`haco_jax.training.episode.step`)
        and what it triggers. Simulated mode: the updates, evaluations and checkpoints. Real-time
        mode (``lock``: the learner thread's, held while the step touches the gate, env and
        buffer, and while it checkpoints): the window and checkpoints, no updates."""
        c, realtime = self.carry, lock is not None
        action, c.act_key = self.learner.act(self.state, c.obs, c.act_key)
        with lock or contextlib.nullcontext():
            row, c.obs, terminated, truncated, info, _ = episode.step(
                self.env, self.gate, c.obs, np.asarray(action, np.float32), c.counters
            )
            self.buffer.add(**row)
        if not realtime:
            self.train_after_step()
        if realtime or self.window is not None or self.config.run.render:
            self.render(row)
        if terminated or truncated:
            self.end_episode(info)
            self.begin_episode()
        with lock or contextlib.nullcontext():
            self.periodic(evaluations=not realtime)

    def periodic(self, steps: Optional[int] = None, evaluations: bool = True) -> None:
        run, steps = self.config.run, self.counters.env_steps if steps is None else steps
        if evaluations and run.eval_every and steps % run.eval_every == 0:
            self.evaluate(run.eval_episodes)
        if evaluations and steps in run.report_at and steps < run.total_steps and run.final_eval_episodes:
            self.evaluate(run.final_eval_episodes, kind="report")
        if run.checkpoint_every and steps % run.checkpoint_every == 0:
            self.save_checkpoint()

    def evaluate(self, episodes: int, kind: str = "periodic") -> dict:
        """The deterministic policy on ``episodes`` test scenes, with the learner's diagnostics of
        the training episodes since the last periodic evaluation (:class:`EvalLog`)."""
        since = self.buffer.total_added - (self.config.run.eval_every or self.buffer.total_added)
        return self.evals.evaluate(
            self.learner.policy(self.state), self.eval_env, episodes, self.counters,
            lambda: self.learner.diagnostics(self.state, self.buffer, since), kind, self.progress_steps(),
        )  # fmt: skip

    def render(self, row: Optional[dict] = None) -> None:
        """Draw the driving window with the HUD (the window made on first use)."""
        from haco_jax.training.realtime import render

        self.window = render(self.window, self.env, self.counters, self.gate, row)

    # ------------------------------------------------------------------------------ finishing
    def finish(self, interrupted: bool, signum: Optional[int] = None, frame_stats: Optional[dict] = None) -> dict:
        """Final evaluation (unless interrupted), checkpoint, policy file, summary and plots; the
        signal that ended the run (``signum``) and real-time mode's ``frame_stats`` are recorded."""
        run, c = self.config.run, self.counters
        self.interrupt_signal = signum if signum is not None else self.interrupt_signal
        self.sync_update_metrics()
        if not interrupted and run.final_eval_episodes and self.evals.final is None:
            self.evaluate(run.final_eval_episodes, kind="final")
            self.evals.report_final_at(run.report_at, self.progress_steps(), c)
        self.save_checkpoint()
        meta = {"env_steps": c.env_steps, "updates": c.updates, "interrupted": interrupted}
        save_run_files(self.run_dir, self.state, self.learner.method, self.env, meta)
        summary = self.summary(interrupted, frame_stats)
        self.run_dir.write_summary(summary)
        self.run_dir.flush()
        self.run_dir.plot()
        return summary

    def summary(self, interrupted: bool = False, frame_stats: Optional[dict] = None) -> dict:
        evals, learner, wall_s = self.evals, self.learner, self.wall_seconds()
        s = run_summary(self.counters, learner.method, evals.final, evals.reports, wall_s, interrupted, frame_stats)
        return offline.offline_summary(s, learner.config.demos, len(self.buffer)) if learner.offline else s

    def close(self) -> None:
        setup.close_all(self.gate, self.window, (self.env, self.eval_env), self.run_dir)

    # ------------------------------------------------------------------------------ the carry
    def state_dict(self) -> LoopState:
        """The loop's carry: everything a checkpoint holds beside the train state and the buffer."""
        parts = {**self.carry.state_dict(), **self.schedule.state_dict(), **self.evals.state_dict()}
        return LoopState(**parts, metrics_rows=self.run_dir.metrics_rows)

    def load_state_dict(self, saved: LoopState, arrays: dict) -> None:
        """Put back a checkpoint's carry (``saved``) and its ``arrays`` (the buffer, unless offline:
        the demo buffer this trainer loaded; the prefetched update block's rows)."""
        if not self.learner.offline:
            self.buffer = self.schedule.buffer = resume_lib.buffer_from_arrays(arrays, self.buffer.capacity)
        self.schedule.load_state_dict(saved, arrays.get(resume_lib.PREFETCH))
        self.evals.load_state_dict(saved)
        self.carry = Carry.from_loop_state(saved)

    def save_checkpoint(self) -> None:
        """Checkpoint the train state, the buffer (not an offline learner's demo file) and the carry."""
        arrays = resume_lib.checkpoint_arrays(None if self.learner.offline else self.buffer, self.schedule.prefetched)
        keep = self.config.run.keep_checkpoints
        resume_lib.save_checkpoint(self.run_dir, keep, self.progress_steps(), self.state, self.state_dict(), arrays)

    def _resume(self) -> None:
        """Continue from the newest intact checkpoint (:mod:`haco_jax.training.resume`): first
        everything in memory (settings checked, checkpoint restored, the current episode
        replayed), then, once nothing can refuse it any more, the run folder's files."""
        saved, restored = resume_lib.restore(self.run_dir, self.config, self.state)
        if restored is None:  # stopped before its first save: nothing to keep
            return resume_lib.start_afresh(self.run_dir, self.config)
        self.state = restored.state
        self.load_state_dict(restored.carry, restored.arrays)
        with resume_lib.how_to_continue_on_refusal(saved, self.config.to_dict()):
            replayed = self._replay_episode()
        resume_lib.accept(self.run_dir, self.config, saved, self.counters.env_steps, restored.carry.metrics_rows)
        self.evals.write()
        if not self.learner.offline and not replayed:
            # a person's gate cannot be replayed: keep the data, record the cut episode, start afresh
            if self.counters.ep_steps:
                self.end_episode({"interrupted": True})
            self.begin_episode()

    def _replay_episode(self) -> bool:
        """Rebuild the env and gate state mid-episode by replaying the stored steps
        (:func:`~haco_jax.training.resume.replay_episode`); ``False`` where it is not replayed."""
        c = self.carry
        if not resume_lib.can_replay(c.episode, self.gate, self.learner.offline):
            return False
        c.obs, c.counters = resume_lib.replay_episode(self.env, self.gate, self.buffer, c.episode, c.counters)
        return True
