"""Crash-safe run folders at the trainer level: SIGTERM or Ctrl-C then resume equals an
uninterrupted run (a second Ctrl-C aborts), a truncated newest checkpoint falls back to the
previous one, a second writer is refused, changed settings on resume are refused (shapes, method;
leaving the folder untouched) or recorded, relative paths, line endings."""

import json
import os
import signal

import pytest

from haco_jax.config import ExperimentConfig, HACOConfig, RunConfig
from haco_jax.loop import Trainer
from tests.run_helpers import eval_record, metrics_rows, scripted_trainer
from tests.tiny_env import TinyDriveEnv


def config(tmp_path, name, total_steps=60, hidden=(16, 16), batch_size=8, update_block=3, **run):
    settings = dict(
        eval_every=20, eval_episodes=1, final_eval_episodes=1, checkpoint_every=0, progress=False, tensorboard=False
    )
    settings.update(run)
    return ExperimentConfig(
        haco=HACOConfig(hidden_sizes=hidden, batch_size=batch_size, learning_starts=4, update_block=update_block),
        run=RunConfig(name=name, run_root=str(tmp_path), total_steps=total_steps, **settings),
    )


def full_run(tmp_path):
    t = scripted_trainer(config(tmp_path, "full"))
    summary = t.run()
    t.close()
    return summary


def test_sigterm_mid_run_saves_and_resume_equals_an_uninterrupted_run(tmp_path):
    full = full_run(tmp_path)
    t = scripted_trainer(config(tmp_path, "part"))
    step_once = t.step_once

    def step_then_signal():
        step_once()
        if t.counters.env_steps == 32:  # mid-episode, mid-block
            os.kill(os.getpid(), signal.SIGTERM)

    t.step_once = step_then_signal
    part = t.run()
    t.close()
    assert part["interrupted"] and part["env_steps"] == 32
    assert os.path.exists(tmp_path / "part" / "summary.json") and os.path.isdir(
        tmp_path / "part" / "checkpoints" / "32"
    )
    resumed = scripted_trainer(config(tmp_path, "part"), resume=True)
    done = resumed.run()
    resumed.close()
    full_rows = metrics_rows(tmp_path / "full")
    assert full_rows == metrics_rows(tmp_path / "part") and len(full_rows) >= 8
    assert eval_record(tmp_path / "full") == eval_record(tmp_path / "part")
    for key in ("env_steps", "updates", "takeover_steps", "total_intervention_cost", "test"):
        assert full[key] == done[key], key
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored


def test_a_truncated_newest_checkpoint_falls_back_to_the_previous_one(tmp_path, capsys):
    full_run(tmp_path)
    t = scripted_trainer(config(tmp_path, "part", checkpoint_every=20))
    t.run(max_steps=50)  # checkpoints 20, 40 and the interruption's 50
    t.close()
    newest = tmp_path / "part" / "checkpoints" / "50"
    victim = max((p for p in newest.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)  # buffer rows
    with open(victim, "r+b") as f:
        f.truncate(victim.stat().st_size // 2)
    capsys.readouterr()
    resumed = scripted_trainer(config(tmp_path, "part", checkpoint_every=20), resume=True)
    warning = [line for line in capsys.readouterr().err.splitlines() if "checkpoint 50" in line]
    assert len(warning) == 1 and "40" in warning[0]
    assert resumed.counters.env_steps == 40
    resumed.run()
    resumed.close()
    assert metrics_rows(tmp_path / "full") == metrics_rows(tmp_path / "part")


def test_a_second_writer_is_refused_in_one_line(tmp_path):
    from haco_jax.runs.lock import RunLockedError

    first = scripted_trainer(config(tmp_path, "run"))
    first.run(max_steps=10)
    with pytest.raises(RunLockedError) as err:
        scripted_trainer(config(tmp_path, "run"), resume=True)
    assert len(str(err.value).splitlines()) == 1 and "in use" in str(err.value)
    first.close()
    second = scripted_trainer(config(tmp_path, "run"), resume=True)  # the lock is gone with the first writer
    second.close()


def test_resume_refuses_another_network_shape_and_records_other_changes(tmp_path):
    from haco_jax.training.resume import ResumeError

    t = scripted_trainer(config(tmp_path, "run"))
    t.run(max_steps=12)
    t.close()
    with pytest.raises(ResumeError, match="hidden_sizes"):
        scripted_trainer(config(tmp_path, "run", hidden=(32, 32)), resume=True)
    resumed = scripted_trainer(config(tmp_path, "run", batch_size=4, total_steps=80), resume=True)
    resumed.run()
    resumed.close()
    saved = json.load(open(tmp_path / "run" / "config.json"))
    assert saved["haco"]["batch_size"] == 4 and saved["run"]["total_steps"] == 80
    [override] = saved["overrides"]
    assert override["env_step"] == 12
    assert override["changes"]["haco.batch_size"] == [8, 4] and override["changes"]["run.total_steps"] == [60, 80]
    assert ExperimentConfig.from_dict(saved).haco.batch_size == 4
    assert resumed.learning.buffer.capacity >= 81  # grown, not wrapped over the oldest rows
    summary = json.load(open(tmp_path / "run" / "summary.json"))
    assert summary["run_dir"] == "." and summary["env_steps"] == 80
    raw = open(tmp_path / "run" / "metrics.csv", "rb").read()
    assert b"\r" not in raw and raw.endswith(b"\n")


def test_resume_of_a_folder_without_checkpoint_starts_it_again(tmp_path, capsys):
    full_run(tmp_path)
    scripted_trainer(config(tmp_path, "run")).close()  # stopped before its first save
    t = scripted_trainer(config(tmp_path, "run"), resume=True)
    assert "no checkpoint" in capsys.readouterr().out
    t.run()
    t.close()
    assert metrics_rows(tmp_path / "full") == metrics_rows(tmp_path / "run")


def test_cli_second_writer_and_bad_resume_are_one_line_errors(tmp_path, capsys):
    from haco_jax.cli import main
    from haco_jax.runs.lock import RunLock

    flags = [
        "--run.run_root",
        str(tmp_path),
        "--run.name",
        "r",
        "--run.total_steps",
        "30",
        "--run.eval_every",
        "0",
        "--run.final_eval_episodes",
        "0",
        "--run.progress",
        "false",
        "--run.tensorboard",
        "false",
        "--haco.hidden_sizes",
        "8,8",
        "--haco.batch_size",
        "4",
        "--haco.learning_starts",
        "10",
    ]
    assert main(["train", *flags]) == 0
    capsys.readouterr()
    with RunLock(str(tmp_path / "r")):  # another writer holds the folder
        assert main(["train", "--resume", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "in use" in err
    assert main(["train", "--resume", str(tmp_path / "r"), "--haco.hidden_sizes", "4,4"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "hidden_sizes" in err
    assert main(["train", "--resume", str(tmp_path / "r"), "--method", "sac-rs"]) == 2
    assert "--method haco" in capsys.readouterr().err


def test_resuming_a_persons_session_records_the_cut_episode(tmp_path):
    from haco_jax.human.keyboard import KeyboardGate

    cfg = config(tmp_path, "drive", total_steps=20, eval_every=0)

    def session(resume):
        return Trainer(cfg, env=TinyDriveEnv(5), eval_env=TinyDriveEnv(5), gate=KeyboardGate(),
                       run_dir=str(tmp_path / "drive"), resume=resume)  # fmt: skip

    t = session(False)
    t.run(max_steps=7)  # one whole episode (5 steps) and 2 steps of the next
    t.close()
    t = session(True)
    t.run()
    t.close()
    lengths = [int(r["length"]) for r in metrics_rows(tmp_path / "drive")]
    assert lengths == [5, 2, 5, 5]  # then 3 steps of an episode the end of the run cut (no row)
    assert [int(r["env_steps"]) for r in metrics_rows(tmp_path / "drive")][:3] == [5, 7, 12]


class SignalInStep(TinyDriveEnv):
    """A ``TinyDriveEnv`` that sends this process ``signals`` in the middle of its ``at``-th
    ``step`` (counted from 1 over its life), as a person's Ctrl-C or a ``kill`` lands mid-step."""

    def __init__(self, length, at, signals):
        super().__init__(length)
        self.at, self.signals, self.steps = at, list(signals), 0

    def step(self, action):
        self.steps += 1
        if self.steps == self.at:
            for sig in self.signals:
                os.kill(os.getpid(), sig)
        return super().step(action)


def signalled_trainer(cfg, at, signals, resume=False):
    from haco_jax.human import ScriptedGate
    from tests.run_helpers import HUMAN, SCHEDULE

    return Trainer(cfg, env=SignalInStep(7, at, signals), eval_env=TinyDriveEnv(7),
                   gate=ScriptedGate(SCHEDULE, human_action=HUMAN),
                   run_dir=os.path.join(cfg.run.run_root, cfg.run.name), resume=resume)  # fmt: skip


_UNINTERRUPTED: dict = {}


def uninterrupted(tmp_path_factory, update_block):
    """The run folder of the uninterrupted 80-step run with blocks of ``update_block`` (made once)."""
    if update_block not in _UNINTERRUPTED:
        root = tmp_path_factory.mktemp(f"full{update_block}")
        t = scripted_trainer(config(root, "full", total_steps=80, update_block=update_block))
        t.run()
        t.close()
        _UNINTERRUPTED[update_block] = root / "full"
    return _UNINTERRUPTED[update_block]


SLOW = pytest.mark.slow  # `make test-slow`: the default run keeps one case per behaviour


@pytest.mark.parametrize(
    "sig, update_block",
    [pytest.param(signal.SIGINT, 25, id="SIGINT-block25"),
     pytest.param(signal.SIGTERM, 25, id="SIGTERM-block25", marks=SLOW),
     pytest.param(signal.SIGINT, 1, id="SIGINT-block1", marks=SLOW),
     pytest.param(signal.SIGTERM, 1, id="SIGTERM-block1", marks=SLOW)],
)  # fmt: skip
def test_ctrl_c_and_sigterm_mid_step_resume_to_the_uninterrupted_policy(
    tmp_path, tmp_path_factory, sig, update_block, ctrl_c
):
    """The signal lands inside env step 32 (mid-episode; with blocks of 25, mid-block): the step
    completes, the checkpoint is taken there, and the resumed run's policy.msgpack is the
    uninterrupted run's, byte for byte (Ctrl-C used to land mid-step: another policy)."""
    full = uninterrupted(tmp_path_factory, update_block)
    cfg = config(tmp_path, "part", total_steps=80, update_block=update_block)
    t = signalled_trainer(cfg, at=32, signals=[sig])
    part = t.run()
    t.close()
    assert part["interrupted"] and part["env_steps"] == 32 and t.interrupt_signal == sig
    assert len(t.learning.buffer) == 32 and os.path.isdir(tmp_path / "part" / "checkpoints" / "32")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
    resumed = scripted_trainer(cfg, resume=True)
    resumed.run()
    resumed.close()
    assert (tmp_path / "part" / "policy.msgpack").read_bytes() == (full / "policy.msgpack").read_bytes()
    assert metrics_rows(full) == metrics_rows(tmp_path / "part")
    assert eval_record(full) == eval_record(tmp_path / "part")


def test_a_second_ctrl_c_aborts_at_once_without_saving(tmp_path, capfd, ctrl_c):
    from haco_jax.training.signals import RunAborted

    cfg = config(tmp_path, "part", total_steps=80)
    t = signalled_trainer(cfg, at=32, signals=[signal.SIGINT, signal.SIGINT])
    with pytest.raises(RunAborted):
        t.run()
    t.close()
    assert "Ctrl-C again aborts without saving" in capfd.readouterr().err  # the first one's notice
    assert not os.path.exists(tmp_path / "part" / "summary.json")
    assert not os.path.exists(tmp_path / "part" / "checkpoints" / "32")
    assert not os.path.exists(tmp_path / "part" / ".lock")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.parametrize(
    "sig", [pytest.param(signal.SIGINT, id="SIGINT"), pytest.param(signal.SIGTERM, id="SIGTERM", marks=SLOW)]
)
def test_realtime_mode_finishes_the_frame_a_signal_lands_in(tmp_path, sig, ctrl_c):
    """Real time (a person's pace, a learner thread: no exact resume to compare): the signal
    inside env step 10 ends the run after that step, with its buffer row, saved."""
    cfg = config(tmp_path, "rt", total_steps=200, eval_every=0, realtime=True, policy_hz=100.0, render=False)
    t = signalled_trainer(cfg, at=10, signals=[sig])
    summary = t.run()
    t.close()
    assert summary["interrupted"] and t.interrupt_signal == sig
    assert summary["env_steps"] == 10 and len(t.learning.buffer) == 10
    assert os.path.isdir(tmp_path / "rt" / "checkpoints" / "10")


def folder_snapshot(path):
    """``{relative path: bytes}`` of every file under ``path``."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_a_refused_resume_changes_nothing_on_disk_and_says_how_to_go_on(tmp_path):
    """A changed setting that makes the replay diverge (here: a human who takes over elsewhere,
    with a changed batch size and TensorBoard on) is refused before config.json, metrics.csv,
    eval.json or tb/ are touched; the plain resume afterwards continues as if nothing happened."""
    from haco_jax.human import ScriptedGate
    from haco_jax.training.resume import ResumeError
    from tests.run_helpers import HUMAN

    full_run(tmp_path)
    t = scripted_trainer(config(tmp_path, "part"))
    t.run(max_steps=12)  # mid-episode 2, whose takeovers (steps 9, 10) the replay checks
    t.close()
    before = folder_snapshot(tmp_path / "part")
    changed = config(tmp_path, "part", batch_size=4, tensorboard=True)
    with pytest.raises(ResumeError) as err:
        Trainer(changed, env=TinyDriveEnv(7), eval_env=TinyDriveEnv(7), gate=ScriptedGate(set(), human_action=HUMAN),
                run_dir=str(tmp_path / "part"), resume=True)  # fmt: skip
    assert folder_snapshot(tmp_path / "part") == before
    message = str(err.value)
    assert len(message.splitlines()) == 1 and "diverged at buffer row 9" in message
    assert "haco.batch_size 8 -> 4" in message and "run.tensorboard False -> True" in message
    assert "resume with the old values (--haco.batch_size 8 --run.tensorboard false)" in message
    assert "new run folder (--run.name NEW)" in message
    resumed = scripted_trainer(config(tmp_path, "part"), resume=True)
    resumed.run()
    resumed.close()
    assert metrics_rows(tmp_path / "full") == metrics_rows(tmp_path / "part")
    assert "overrides" not in json.load(open(tmp_path / "part" / "config.json"))
