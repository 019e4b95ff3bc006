"""Orderly shutdown on Ctrl-C/SIGTERM/SIGHUP, and output that survives a dead terminal pipe.

* :func:`graceful_shutdown` turns SIGINT (Ctrl-C), SIGTERM (``kill``, a scheduler's preemption)
  and SIGHUP (the terminal or ssh session went away) into :class:`RunInterrupted`, a
  ``KeyboardInterrupt``, so the loop's ``except KeyboardInterrupt`` path saves a checkpoint and
  exits; the loops defer it to the end of a step, where the run's state is whole. A second
  Ctrl-C raises :class:`RunAborted` at once (nothing more is saved).
* :func:`safe_progress` is a tqdm bar on stderr whose writes never raise: after ``haco train |
  tee log`` loses its reader (Ctrl-C kills ``tee`` too), the first failed write disables the bar
  instead of killing the run with ``BrokenPipeError`` in the middle of a save.
* :func:`protect_stdout` does the same for ``print``: ``haco train | head -1`` finishes its run.

The command's exit status for each way a run ends is :mod:`haco_jax.exit_codes`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any, TextIO

from tqdm import tqdm

DEFAULT_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

#: What the first Ctrl-C prints (stderr) while a deferring loop finishes its step.
CTRL_C_NOTICE = "\nCtrl-C: saving a checkpoint at the end of this step (Ctrl-C again aborts without saving)\n"


class RunInterrupted(KeyboardInterrupt):
    """A shutdown signal arrived; ``signal_name`` is e.g. ``"SIGTERM"``, ``signum`` its number."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.signal_name = signal.Signals(signum).name
        super().__init__(f"received {self.signal_name}")


class RunAborted(BaseException):
    """A second Ctrl-C while a run was stopping: abort at once, saving nothing more. Not a
    ``KeyboardInterrupt``, so no ``except KeyboardInterrupt`` save path catches it."""

    def __init__(self, signum: int = signal.SIGINT):
        self.signum = int(signum)
        self.signal_name = signal.Signals(signum).name
        super().__init__(f"aborted by a second {self.signal_name}")


class ShutdownState:
    """What :func:`graceful_shutdown` yields: ``signal_name`` of the first signal, or None."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self.signum: int | None = None
        self.ignored: list[str] = []  # names of the further signals that were ignored

    def raise_if_requested(self) -> None:
        """Raise :class:`RunInterrupted` if a (deferred) signal arrived."""
        if self.signum is not None:
            raise RunInterrupted(self.signum)

    @property
    def requested(self) -> bool:
        return self.signal_name is not None


@contextlib.contextmanager
def graceful_shutdown(signals=DEFAULT_SIGNALS, defer: bool = False) -> Iterator[ShutdownState]:
    """Within the block, the first of ``signals`` (default SIGINT, SIGTERM, SIGHUP) raises
    :class:`RunInterrupted` in the main thread at its next Python bytecode (a blocking C call,
    e.g. a jitted step, finishes first). With ``defer`` it only sets ``state.signal_name``, and the
    caller raises :class:`RunInterrupted` (:meth:`ShutdownState.raise_if_requested`) where its state
    is whole, e.g. between two env steps: an interruption in the middle of a step (the policy key
    drawn, its buffer row not yet written) would save a checkpoint that cannot continue exactly.
    A first SIGINT prints :data:`CTRL_C_NOTICE` to stderr when deferred.
    Every further SIGTERM / SIGHUP is *ignored* until the block exits (recorded in
    ``state.ignored``), so the checkpoint saved in the ``except KeyboardInterrupt`` handler —
    which must therefore run inside the block — is not cut short; a further SIGINT (the person
    pressed Ctrl-C again) raises :class:`RunAborted` at once. A signal ignored on entry stays
    ignored (``nohup`` ignores SIGHUP; a shell script's ``cmd &`` starts ``cmd`` with SIGINT
    ignored). On exit the previous handlers are restored.

    Outside the main thread signal handlers cannot be installed: the block then runs unchanged.
    """
    state = ShutdownState()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def handler(signum, frame):
        if state.signal_name is not None:
            if signum == signal.SIGINT:
                raise RunAborted(signum)
            state.ignored.append(signal.Signals(signum).name)
            return
        state.signal_name = signal.Signals(signum).name
        state.signum = int(signum)
        if not defer:
            raise RunInterrupted(signum)
        if signum == signal.SIGINT:
            _write_stderr(CTRL_C_NOTICE)

    previous = {}
    try:
        for sig in signals:
            if signal.getsignal(sig) is signal.SIG_IGN:  # nohup, or `&` in a script: stays ignored
                continue
            previous[sig] = signal.signal(sig, handler)
        yield state
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


def _write_stderr(text: str) -> None:
    """Write ``text`` to fd 2 unbuffered (safe inside a signal handler); errors are dropped."""
    try:
        os.write(2, text.encode())
    except OSError:
        pass


class _SafeStream:
    """File wrapper whose ``write``/``flush`` swallow ``OSError``/``ValueError``: after the first
    failure (dead pipe, closed file) it drops everything and calls ``on_broken`` once."""

    def __init__(self, stream: TextIO):
        self._stream = stream
        self.broken = False
        self.on_broken = None

    def _fail(self) -> None:
        if not self.broken:
            self.broken = True
            if self.on_broken is not None:
                self.on_broken()

    def write(self, text: str) -> int:
        if self.broken:
            return len(text)
        try:
            return self._stream.write(text)
        except (OSError, ValueError):
            self._fail()
            return len(text)

    def flush(self) -> None:
        if self.broken:
            return
        try:
            self._stream.flush()
        except (OSError, ValueError):
            self._fail()

    def isatty(self) -> bool:
        try:
            return bool(self._stream.isatty())
        except (OSError, ValueError, AttributeError):
            return False

    def __getattr__(self, name: str) -> Any:  # encoding, fileno, ...
        return getattr(self._stream, name)


def safe_progress(
    total: int | None, desc: str = "", enabled: bool = True, file: TextIO | None = None, **kwargs: Any
) -> tqdm:
    """A ``tqdm`` bar (``total`` steps, label ``desc``; ``enabled=False``: a silent no-op bar)
    writing to ``file`` (default: the current ``sys.stderr``). Its writes never raise: the
    first ``OSError``/``BrokenPipeError``/``ValueError`` from the stream disables the bar for
    good (``update``/``set_postfix``/``close`` keep working and print nothing). Extra keyword
    arguments go to ``tqdm``."""
    stream = _SafeStream(file if file is not None else sys.stderr)
    bar = tqdm(total=total, desc=desc, disable=not enabled, file=stream, **kwargs)
    if stream.broken:  # the first draw already failed
        bar.disable = True

    def disable() -> None:
        bar.disable = True

    stream.on_broken = disable
    return bar


@contextlib.contextmanager
def protect_stdout() -> Iterator[None]:
    """Within the block, ``sys.stdout`` writes never raise: after the first failed write (the
    reader of ``haco train | head -1`` is gone) everything printed is dropped and fd 1 is pointed
    at ``os.devnull``, so neither a later ``print`` nor the interpreter's final flush fails the
    run with ``BrokenPipeError``. The block's end flushes and puts the previous ``sys.stdout`` back."""
    previous = sys.stdout
    if previous is None or isinstance(previous, _SafeStream):
        yield
        return
    stream = _SafeStream(previous)

    def silence() -> None:
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, previous.fileno())
            finally:
                os.close(devnull)
        except (OSError, ValueError, AttributeError):  # no real fd (e.g. captured by pytest)
            pass

    stream.on_broken = silence
    sys.stdout = stream
    try:
        yield
    finally:
        stream.flush()
        if sys.stdout is stream:
            sys.stdout = previous
