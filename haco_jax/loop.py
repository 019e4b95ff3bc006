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
:class:`~haco_jax.training.loop_state.LoopState` a checkpoint holds. The learner's side (its train
state, buffer and update schedule) is ``Trainer.learning``, a
:class:`~haco_jax.training.learning.Learning`, which assigns its own fields (the real-time learner
thread hands its updates back through :meth:`~haco_jax.training.learning.Learning.receive_update`).
The modules around the loop take what they use; only this module assigns the trainer's fields.
Resume (``Trainer(..., resume=True)``, :mod:`haco_jax.training.resume`) continues from the newest
intact checkpoint and reproduces exactly the metrics an uninterrupted run would have. Real-time mode
(``run.realtime``, a person at the keyboard / gamepad) is :mod:`haco_jax.training.realtime`. SIGTERM,
SIGHUP and Ctrl-C end a run like an interruption, at the end of a step: checkpoint, summary and
policy are saved (the exit status of each: :mod:`haco_jax.exit_codes`).
"""

from __future__ import annotations

import contextlib
import functools
import os
from typing import ContextManager, Optional

from haco_jax.learners import make_learner
from haco_jax.runs.folder import RunDir
from haco_jax.runs.policy_file import save_run_files
from haco_jax.training import drive, episode, loop_state, offline, realtime, setup, tb_updates
from haco_jax.training import resume as resume_lib
from haco_jax.training.eval_log import EvalLog, evaluations_due
from haco_jax.training.learning import Learning
from haco_jax.training.loop_state import Carry, Counters, LoopState, episode_seed, run_summary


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
        self.config, run, self.window = config, config.run, window
        self.learner = learner or make_learner(config)
        columns = list(loop_state.METRIC_COLUMNS) + list(self.learner.metric_keys)  # metrics.csv
        self.run_dir = RunDir(run_dir or os.path.join(run.run_root, run.name), columns, resume)
        self.run_dir.lock()
        try:
            self.env, self.eval_env, self.gate = setup.parts(config, env, eval_env, gate)
            self.learning = Learning(self.learner, *setup.dims(self.env), run.seed, run.total_steps)
            self.evals = EvalLog(self.run_dir)
            self.carry = Carry.fresh(run.seed)
            self.interrupt_signal: Optional[int] = None  # the signal that ended run(), if one did
            if resume:  # writes nothing until the resume is accepted (opens TensorBoard then)
                self._resume()
            else:
                resume_lib.open_outputs(self.run_dir, config)
                self.learning.warm_start(run.seed)
                resume_lib.start_files(self.run_dir, config)
        except BaseException:
            self.run_dir.close()
            raise

    @property
    def counters(self) -> Counters:
        """The run's counters (``carry.counters``)."""
        return self.carry.counters

    def progress_steps(self) -> int:
        """What ``run.total_steps`` counts: env steps; offline, update ticks (updates done + owed)."""
        return self.learning.progress(self.counters)

    def begin_episode(self) -> None:
        c, run, added = self.carry, self.config.run, self.learning.buffer.total_added
        seed = episode_seed(run.seed, c.counters.episodes)
        c.obs = episode.reset(self.env, self.gate, seed)
        c.counters.start_episode()
        c.episode = resume_lib.episode_start(seed, added, c.counters, self.gate, run.realtime)

    def end_episode(self, info: dict) -> None:
        self.sync_update_metrics()
        row = {**self.counters.end_episode(info, self.carry.wall_seconds()), **self.carry.last_update_metrics}
        self.run_dir.append_metrics(row)
        self.run_dir.scalars("train", row, self.counters.env_steps, skip=("episode", "env_steps"))

    def train_after_step(self) -> None:
        """The updates owed after this env step, and their TensorBoard rows (``run.tb_update_every``)."""
        c, every, learning = self.counters, self.config.run.tb_update_every, self.learning
        before, c.updates = c.updates, c.updates + learning.after_step(c.env_steps)
        if c.updates > before:
            since = learning.buffer.total_added - max(1, every // max(self.learner.updates_per_step, 1))
            diagnostics = functools.partial(learning.diagnostics, since)
            tb_updates.log_updates(self.run_dir, every, before, c, learning.schedule.metrics, diagnostics)

    def update_tick(self) -> None:
        """One offline tick (no env step): the updates owed, the metrics row, evaluations, checkpoints."""
        run, step = self.config.run, self.progress_steps() + 1
        self.counters.updates += self.learning.after_step(step)
        if step == run.total_steps or (run.eval_every and step % run.eval_every == 0):
            self.sync_update_metrics()
            offline.log_row(self.run_dir, self.counters, self.carry.wall_seconds(), self.carry.last_update_metrics)
        self.periodic(step)

    def sync_update_metrics(self) -> None:
        self.carry.last_update_metrics = self.learning.schedule.last_metrics() or self.carry.last_update_metrics

    def run(self, max_steps: Optional[int] = None) -> dict:
        """Train until ``run.total_steps`` env steps (gradient steps offline; or ``max_steps``
        more in this call, which then saves as an interruption would). Returns the run summary."""
        run, online, c = self.config.run, not self.learner.offline, self.counters
        stop_at = run.total_steps if max_steps is None else min(run.total_steps, self.progress_steps() + max_steps)
        start = self.begin_episode if online and self.carry.obs is None else None
        if run.realtime and online:
            return realtime.run_realtime(
                run, stop_at, self.step_once, self.gate, c, self.learning, self.render, self.finish, start
            )

        def more() -> bool:
            return self.progress_steps() < stop_at and not (online and self.gate.quit_requested)

        def postfix() -> dict:
            return drive.progress_postfix(c, self.evals.last_success(), self.carry.wall_seconds())

        tick, unit, shown = (self.step_once, "step", postfix) if online else (self.update_tick, "update", None)
        wall = self.carry.wall_seconds()
        return drive.drive_to_end(run, tick, more, self.progress_steps, wall, self.finish, unit, start, shown)

    def step_once(self, lock: Optional[ContextManager] = None) -> None:
        """One env step (policy, gate, env, buffer row: :func:`haco_jax.training.episode.step`) and
        what it triggers. Simulated mode: updates, evaluations, checkpoints. Real-time mode (``lock``:
        the learner thread's, held while the step touches gate, env, buffer and checkpoints): the
        window and checkpoints, no updates."""
        c, live = self.carry, lock is not None
        action, c.act_key = self.learning.act(c.obs, c.act_key)
        with lock or contextlib.nullcontext():
            row, c.obs, terminated, truncated, info, _ = episode.step(self.env, self.gate, c.obs, action, c.counters)
            self.learning.buffer.add(**row)
        if not live:
            self.train_after_step()
        if live or self.window is not None or self.config.run.render:
            self.render(row)
        if terminated or truncated:
            self.end_episode(info)
            self.begin_episode()
        with lock or contextlib.nullcontext():
            self.periodic(evaluations=not live)

    def periodic(self, steps: Optional[int] = None, evaluations: bool = True) -> None:
        """The evaluations (unless not ``evaluations``) and checkpoint due at ``steps`` (default: env steps)."""
        run, steps = self.config.run, self.counters.env_steps if steps is None else steps
        for episodes, kind in evaluations_due(run, steps) if evaluations else ():
            self.evaluate(episodes, kind)
        if run.checkpoint_every and steps % run.checkpoint_every == 0:
            self.save_checkpoint()

    def evaluate(self, episodes: int, kind: str = "periodic") -> dict:
        """The deterministic policy on ``episodes`` test scenes, with the learner's diagnostics of
        the training episodes since the last periodic evaluation (:class:`EvalLog`)."""
        learning, added = self.learning, self.learning.buffer.total_added
        diagnostics = functools.partial(learning.diagnostics, added - (self.config.run.eval_every or added))
        return self.evals.evaluate(
            learning.policy(), self.eval_env, episodes, self.counters, diagnostics, kind, self.progress_steps()
        )

    def render(self, row: Optional[dict] = None) -> None:
        """Draw the driving window with the HUD (the window made on first use)."""
        self.window = realtime.render(self.window, self.env, self.counters, self.gate, row)

    def finish(self, interrupted: bool, signum: Optional[int] = None, frame_stats: Optional[dict] = None) -> dict:
        """Final evaluation (unless interrupted), checkpoint, policy file, summary (returned) and
        plots; the signal that ended the run (``signum``) and real-time ``frame_stats`` are recorded."""
        run, c, evals, learner = self.config.run, self.counters, self.evals, self.learner
        self.interrupt_signal = signum if signum is not None else self.interrupt_signal
        self.sync_update_metrics()
        if not interrupted and run.final_eval_episodes and evals.final is None:
            self.evaluate(run.final_eval_episodes, kind="final")
            evals.report_final_at(run.report_at, self.progress_steps(), c)
        self.save_checkpoint()
        meta = {"env_steps": c.env_steps, "updates": c.updates, "interrupted": interrupted}
        save_run_files(self.run_dir, self.learning.state, learner.method, self.env, meta)
        wall = self.carry.wall_seconds()
        summary = run_summary(c, learner.method, evals.final, evals.reports, wall, interrupted, frame_stats)
        summary = self.learning.summary(summary)
        self.run_dir.write_final(summary)
        return summary

    def close(self) -> None:
        setup.close_all(self.gate, self.window, (self.env, self.eval_env), self.run_dir)

    def state_dict(self) -> LoopState:
        """The loop's carry: everything a checkpoint holds beside the train state and the buffer."""
        parts = {**self.carry.state_dict(), **self.learning.state_dict(), **self.evals.state_dict()}
        return LoopState(**parts, metrics_rows=self.run_dir.metrics_rows)

    def load_state_dict(self, saved: LoopState) -> None:
        """Put back a checkpoint's carry (``saved``; the learner's side: :meth:`Learning.load_state_dict`)."""
        self.evals.load_state_dict(saved)
        self.carry = Carry.from_loop_state(saved)

    def save_checkpoint(self) -> None:
        """Checkpoint the train state, the buffer (not an offline learner's demo file) and the carry."""
        keep, state, arrays = self.config.run.keep_checkpoints, self.learning.state, self.learning.checkpoint_arrays()
        resume_lib.save_checkpoint(self.run_dir, keep, self.progress_steps(), state, self.state_dict(), arrays)

    def _resume(self) -> None:
        """Continue from the newest intact checkpoint (:mod:`haco_jax.training.resume`): first all
        in memory (settings checked, checkpoint restored, the cut episode replayed where it can
        be), then, once nothing can refuse it any more, the run folder's files."""
        saved, restored = resume_lib.restore(self.run_dir, self.config, self.learning.state)
        if restored is None:  # stopped before its first save: nothing to keep
            return resume_lib.start_afresh(self.run_dir, self.config)
        self.learning.load_state_dict(restored.state, restored.carry, restored.arrays)
        self.load_state_dict(restored.carry)
        c, offline_run, buffer = self.carry, self.learner.offline, self.learning.buffer
        replayed = resume_lib.can_replay(c.episode, self.gate, offline_run)
        if replayed:  # the env and gate mid-episode, rebuilt from the stored steps
            with resume_lib.how_to_continue_on_refusal(saved, self.config.to_dict()):
                c.obs, c.counters = resume_lib.replay_episode(self.env, self.gate, buffer, c.episode, c.counters)
        resume_lib.accept(self.run_dir, self.config, saved, self.counters.env_steps, restored.carry.metrics_rows)
        self.evals.write()
        if not offline_run and not replayed:
            # a person's gate cannot be replayed: keep the data, record the cut episode, start afresh
            if self.counters.ep_steps:
                self.end_episode({"interrupted": True})
            self.begin_episode()
