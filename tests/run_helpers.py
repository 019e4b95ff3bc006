"""Helpers of the trainer tests: a scripted-human run on the tiny env, and a run folder's outputs
without the wall-clock entries (what must agree between an interrupted and an uninterrupted run)."""

import csv
import json
import os

import numpy as np

from haco_jax.human import ScriptedGate
from haco_jax.loop import Trainer
from tests.tiny_env import TinyDriveEnv

HUMAN = np.array([0.5, -0.5], np.float32)
SCHEDULE = {0, 1, 2, 9, 10, 23, 24, 25, 40}  # the scripted human's takeover steps
WALL_CLOCK_COLUMNS = ("wall_s", "updates_per_s")


def scripted_trainer(cfg, resume=False, length=7):
    """A Trainer of ``cfg`` on ``TinyDriveEnv(length)`` with the scripted human of ``SCHEDULE``."""
    return Trainer(
        cfg,
        env=TinyDriveEnv(length),
        eval_env=TinyDriveEnv(length),
        gate=ScriptedGate(SCHEDULE, human_action=HUMAN),
        run_dir=os.path.join(cfg.run.run_root, cfg.run.name),
        resume=resume,
    )


def metrics_rows(run_dir):
    """``metrics.csv`` rows without the wall-clock columns."""
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK_COLUMNS} for r in csv.DictReader(f)]


def eval_record(run_dir):
    """``eval.json`` without its wall-clock list."""
    with open(os.path.join(run_dir, "eval.json")) as f:
        ev = json.load(f)
    ev.pop("wall_s")
    return ev


def run_with_update_spy(t, env, run_dir, method):
    """Run the on-policy trainer ``t`` (rollout length 20, 40 env steps on ``env``, a
    ``tests.test_ppo.RecordingEnv``) with its learner's ``update`` spied, and check that it updates
    exactly at the two rollout boundaries on that rollout's rows, without a human gate, and writes
    the run folder ``run_dir`` of ``method``. Returns the run's summary."""
    calls = []
    update = t.learner.update

    def spy(state, batch):
        calls.append((t.counters.env_steps, np.asarray(batch["obs"]).copy()))
        return update(state, batch)

    t.learner.update = spy
    try:
        assert t.learning.buffer.capacity == 20 and type(t.gate).__name__ == "NullGate"
        summary = t.run()
    finally:
        t.close()
    assert [step for step, _ in calls] == [20, 40] and summary["updates"] == 2
    obs = np.asarray(env.step_obs)
    np.testing.assert_array_equal(calls[0][1], obs[:20])
    np.testing.assert_array_equal(calls[1][1], obs[20:40])
    for name in ("config.json", "metrics.csv", "eval.json", "summary.json", "policy.msgpack"):
        assert (run_dir / name).exists(), name
    assert summary["method"] == method and summary["env_steps"] == 40
    return summary


def full_and_resumed(make, root, name, stop=33):
    """An uninterrupted run ``make(root / "a")`` and one of ``make(root / "b")`` stopped after
    ``stop`` env steps (mid-episode, mid-rollout: ``make`` checkpoints there) then resumed with
    ``make(root / "b", resume=True)``; ``make(path, resume=False)`` returns a Trainer. Checks that
    both run folders (``<root>/{a,b}/<name>``) have the same metrics rows and eval record; returns
    the (full, resumed) trainers, closed."""
    full = make(root / "a")
    try:
        full.run()
    finally:
        full.close()
    part = make(root / "b")
    try:
        part.run(max_steps=stop)
    finally:
        part.close()
    resumed = make(root / "b", resume=True)
    try:
        resumed.run()
    finally:
        resumed.close()
    a, b = root / "a" / name, root / "b" / name
    assert metrics_rows(str(a)) == metrics_rows(str(b))
    assert eval_record(str(a)) == eval_record(str(b))
    return full, resumed
