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
