"""The frame shared by the simulated and offline loops (:func:`haco_jax.training.drive.drive_to_end`):
ticks until done, a finish that is an interruption unless ``total_steps`` is reached, Ctrl-C /
SIGTERM mid-run, the progress bar's live numbers every ``POSTFIX_EVERY`` ticks."""

import types

import pytest

from haco_jax.training import drive


class FakeTrainer:
    """Counts ticks as progress; records what ``finish`` was called with."""

    def __init__(self, total_steps: int):
        run = types.SimpleNamespace(total_steps=total_steps, name="t", progress=False)
        self.config = types.SimpleNamespace(run=run)
        self.steps, self.finished = 0, []

    def progress_steps(self) -> int:
        return self.steps

    def wall_seconds(self) -> float:
        return 0.0

    def finish(self, interrupted: bool, signum=None) -> dict:
        self.finished.append(interrupted)
        return {"interrupted": interrupted, "steps": self.steps}


def drive_to_end(trainer, tick, more, unit, start=None, postfix=None) -> dict:
    """:func:`drive.drive_to_end` with the fake trainer's parts (its finish: an interruption
    when a signal ended the ticks or ``total_steps`` is not reached)."""
    run = trainer.config.run
    return drive.drive_to_end(
        run, tick, more, trainer.progress_steps, trainer.wall_seconds(), trainer.finish, unit, start, postfix
    )


def tick_of(trainer, interrupt_at=None):
    def tick():
        if trainer.steps == interrupt_at:
            raise KeyboardInterrupt
        trainer.steps += 1

    return tick


@pytest.mark.parametrize(
    "stop_at, interrupt_at, expected",
    [(120, None, {"interrupted": False, "steps": 120}),  # reached total_steps
     (70, None, {"interrupted": True, "steps": 70}),  # a max_steps chunk: saved as an interruption
     (120, 33, {"interrupted": True, "steps": 33})],  # Ctrl-C / SIGTERM mid-run
)  # fmt: skip
def test_drive_to_end_finishes_once_with_the_right_interruption_flag(monkeypatch, stop_at, interrupt_at, expected):
    trainer, started, postfixes = FakeTrainer(total_steps=120), [], []
    summary = drive_to_end(
        trainer,
        tick_of(trainer, interrupt_at),
        more=lambda: trainer.steps < stop_at,
        unit="step",
        start=lambda: started.append(trainer.steps),
        postfix=lambda: postfixes.append(trainer.steps) or {},
    )
    assert summary == expected and trainer.finished == [expected["interrupted"]]
    assert started == [0]
    assert postfixes == [s for s in range(1, expected["steps"] + 1) if s % drive.POSTFIX_EVERY == 0]


def test_drive_to_end_without_start_or_postfix():
    trainer = FakeTrainer(total_steps=5)
    assert drive_to_end(trainer, tick_of(trainer), more=lambda: trainer.steps < 5, unit="update") == {
        "interrupted": False,
        "steps": 5,
    }


def test_a_resumed_runs_progress_bar_counts_the_earlier_sessions_time(capsys):
    """Resumed at step 40 after 100 s: the bar's elapsed time starts at 01:40, not 00:00."""
    trainer = FakeTrainer(total_steps=50)
    trainer.steps, trainer.config.run.progress = 40, True
    trainer.wall_seconds = lambda: 100.0
    drive_to_end(trainer, tick_of(trainer), more=lambda: trainer.steps < 50, unit="step")
    bar = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert "50/50 [01:40<00:00" in bar, bar
