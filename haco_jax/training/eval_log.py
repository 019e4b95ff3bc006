"""Test evaluations of a run and their record in ``eval.json`` (:class:`EvalLog`).

Three kinds: *periodic* (every ``run.eval_every`` env steps on ``run.eval_episodes`` test
scenes: ``eval.json["history"]``), *report* (at each ``run.report_at`` step, on
``run.final_eval_episodes`` scenes, with the training counters: ``["reports"][step]``) and
*final* (``["final"]``). Each result is :func:`haco_jax.evaluation.rollout.evaluate`'s summary plus
``env_steps``, ``updates`` and the learner's diagnostics (HACO: Q_int vs the Monte-Carlo
intervention cost, :mod:`haco_jax.evaluation.diagnostics`), also written to TensorBoard.
"""

from __future__ import annotations

from typing import Callable, Optional

from haco_jax.evaluation.rollout import TEST_KEYS, evaluate

TB_PREFIX = {
    "periodic": ("test", "int_q_diag"),
    "report": ("report", "int_q_diag"),
    "final": ("final", "final_int_q_diag"),
}


class EvalLog:
    """The evaluations of one run, written to its :class:`~haco_jax.runs.folder.RunDir`."""

    def __init__(self, run_dir):
        self.run_dir = run_dir
        self.history: list[dict] = []
        self.reports: dict[str, dict] = {}
        self.final: Optional[dict] = None

    def evaluate(
        self,
        policy: Callable,
        eval_env,
        episodes: int,
        counters,
        diagnostics: Callable[[], dict],
        kind: str = "periodic",
        step: int = 0,
    ) -> dict:
        """Evaluate ``policy`` (``obs (O,) -> action (A,)``, deterministic) on ``episodes`` scenes of
        ``eval_env``, with the training ``counters`` at the evaluation and ``diagnostics()``'s
        entries (the learner's, on the recent training episodes); a ``"report"`` is recorded at
        ``step`` (what ``run.total_steps`` counts). Returns the result."""
        c = counters
        result = evaluate(policy, eval_env, episodes)
        result.update(env_steps=c.env_steps, updates=c.updates)
        test_prefix, diag_prefix = TB_PREFIX[kind]
        try:  # a failing diagnostic is a warning, never a lost run
            diag = diagnostics()
        except Exception as err:
            print(f"warning: diagnostics failed: {err!r}")
            diag = {}
        result.update(diag)
        self.run_dir.scalars(diag_prefix, diag, c.env_steps)
        self.run_dir.scalars(test_prefix, {k: result[k] for k in TEST_KEYS}, c.env_steps)
        if kind == "final":
            self.final = result
        elif kind == "periodic":
            self.history.append(result)
        else:
            self.reports[str(step)] = report_entry(c, result)
        self.write()
        return result

    def report_final_at(self, steps, env_steps: int, counters) -> None:
        """A ``report_at`` step at (or beyond) the run's end is reported with the final eval."""
        for step in steps:
            if step >= env_steps and str(step) not in self.reports and self.final is not None:
                self.reports[str(step)] = report_entry(counters, self.final)
        self.write()

    def last_success(self) -> float:
        return self.history[-1]["success_rate"] if self.history else float("nan")

    def write(self) -> None:
        self.run_dir.write_eval(self.history, self.final, self.reports)

    def state_dict(self) -> dict:
        """The evaluations' :class:`~haco_jax.training.loop_state.LoopState` fields."""
        return {"eval_history": self.history, "reports": self.reports}

    def load_state_dict(self, saved) -> None:
        """Put back a checkpoint's (``saved``, a ``LoopState``) evaluations."""
        self.history, self.reports = list(saved.eval_history), dict(saved.reports)


def evaluations_due(run, steps: int) -> list[tuple[int, str]]:
    """The evaluations due at ``steps`` (what ``run.total_steps`` counts) of ``run`` (a
    :class:`~haco_jax.config.RunConfig`), as ``(episodes, kind)``: a periodic one every
    ``run.eval_every``, a report at each ``run.report_at`` step before the end (the final
    evaluation reports the steps at or beyond it: :meth:`EvalLog.report_final_at`)."""
    due = []
    if run.eval_every and steps % run.eval_every == 0:
        due.append((run.eval_episodes, "periodic"))
    if steps in run.report_at and steps < run.total_steps and run.final_eval_episodes:
        due.append((run.final_eval_episodes, "report"))
    return due


def report_entry(counters, result: dict) -> dict:
    """A ``reports`` entry: the training counters at the evaluation and its test metrics."""
    return {
        "env_steps": counters.env_steps,
        "total_safety_violations": counters.safety_violations,
        "takeover_steps": counters.takeover_steps,
        "episodes": counters.episodes,
        "updates": counters.updates,
        "test": {k: result[k] for k in TEST_KEYS},
    }
