"""SIGTERM/SIGHUP become RunInterrupted (a KeyboardInterrupt) and a second signal does not cut
the save short; the progress bar survives a dead pipe."""

import os
import signal
import subprocess
import sys
import textwrap
import threading

import pytest

from haco_jax.training.signals import RunInterrupted, graceful_shutdown, safe_progress

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = textwrap.dedent(
    """
    import os, signal, sys, time
    from haco_jax.training.signals import graceful_shutdown, RunInterrupted

    marker, name = sys.argv[1], sys.argv[2]
    sig = getattr(signal, name)
    before = signal.getsignal(sig)
    with graceful_shutdown() as state:
        try:
            os.kill(os.getpid(), sig)
            for _ in range(1000):  # the handler raises at the next bytecode
                time.sleep(0.01)
            print("no interrupt")
        except KeyboardInterrupt as e:  # the loop's existing path
            assert isinstance(e, RunInterrupted) and e.signal_name == name
            os.kill(os.getpid(), sig)  # a second signal while "saving": ignored
            time.sleep(0.05)
            with open(marker, "w") as f:
                f.write(f"saved {e.signal_name} {state.signal_name} {state.ignored}")
    assert signal.getsignal(sig) is before
    print("exited cleanly")
    """
)


def _default_signals() -> None:
    """In the child: the default dispositions of the stop signals (a signal ignored when a run
    starts stays ignored by design, so the test must not inherit an ignored one)."""
    for sig in (signal.SIGHUP, signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_signal_raises_run_interrupted_and_the_save_completes(tmp_path, name):
    marker = tmp_path / "marker"
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(marker), name],
        cwd=REPO,
        env=env,
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=_default_signals,  # a suite started under nohup must not hand SIGHUP ignored on
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "exited cleanly"
    assert marker.read_text() == f"saved {name} {name} ['{name}']"


def test_deferred_signal_waits_for_the_caller_then_raises():
    """defer=True: the signal only marks the state; the loop raises where its state is whole."""
    steps = []
    with pytest.raises(RunInterrupted) as info:
        with graceful_shutdown(defer=True) as shutdown:
            for k in range(5):
                steps.append(k)
                if k == 1:
                    os.kill(os.getpid(), signal.SIGTERM)
                    steps.append("after the signal, same step")  # not cut short
                shutdown.raise_if_requested()
    assert steps == [0, 1, "after the signal, same step"]
    assert info.value.signal_name == "SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_run_interrupted_is_a_keyboard_interrupt():
    e = RunInterrupted(signal.SIGTERM)
    assert isinstance(e, KeyboardInterrupt) and e.signal_name == "SIGTERM" and str(e) == "received SIGTERM"


def test_handlers_are_restored_and_other_threads_are_left_alone():
    before = signal.getsignal(signal.SIGTERM)
    with graceful_shutdown():
        assert signal.getsignal(signal.SIGTERM) is not before
    assert signal.getsignal(signal.SIGTERM) is before
    seen = []

    def worker():
        with graceful_shutdown() as state:
            seen.append(state.requested)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == [False] and signal.getsignal(signal.SIGTERM) is before


def test_progress_bar_on_a_dead_pipe_never_raises():
    read_fd, write_fd = os.pipe()
    os.close(read_fd)  # nobody reads: every write gets EPIPE (Python ignores SIGPIPE)
    stream = os.fdopen(write_fd, "w", buffering=1)
    bar = safe_progress(100, "train", True, file=stream, mininterval=0)
    for _ in range(100):
        bar.update(1)
        bar.set_postfix(loss=1.0)
    assert bar.disable
    bar.close()
    try:
        stream.close()
    except OSError:
        pass


def test_progress_bar_on_a_closed_file_and_disabled_bar():
    read_fd, write_fd = os.pipe()
    stream = os.fdopen(write_fd, "w")
    stream.close()
    bar = safe_progress(10, "x", True, file=stream, mininterval=0)
    bar.update(5)
    bar.close()
    os.close(read_fd)
    quiet = safe_progress(10, "x", enabled=False)
    quiet.update(10)
    quiet.close()


def test_ctrl_c_is_deferred_like_sigterm_and_a_second_one_aborts(capfd, ctrl_c):
    from haco_jax.training.signals import RunAborted

    steps = []
    with pytest.raises(RunInterrupted) as info:
        with graceful_shutdown(defer=True) as shutdown:
            for k in range(5):
                steps.append(k)
                if k == 1:
                    os.kill(os.getpid(), signal.SIGINT)
                    steps.append("after Ctrl-C, same step")  # not cut short
                shutdown.raise_if_requested()
    assert steps == [0, 1, "after Ctrl-C, same step"] and info.value.signal_name == "SIGINT"
    assert "Ctrl-C again aborts without saving" in capfd.readouterr().err
    with pytest.raises(RunAborted) as aborted:
        with graceful_shutdown(defer=True):
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)  # raises at once, not at the caller's next check
            steps.append("not reached")
    assert steps[-1] != "not reached" and not isinstance(aborted.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


DEAD_PIPE_CHILD = textwrap.dedent(
    """
    import sys
    from haco_jax.training.signals import protect_stdout

    with protect_stdout():
        for k in range(20000):  # far more than a pipe buffer: the writes hit the closed pipe
            print("line", k)
    sys.stderr.write("finished\\n")
    """
)


def test_prints_to_a_dead_stdout_pipe_neither_raise_nor_fail_the_exit():
    """``haco train | head -1``: the reader goes after the first line; the writer still exits 0
    without a BrokenPipeError traceback (also not from the interpreter's final flush)."""
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", DEAD_PIPE_CHILD], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline() == "line 0\n"
    proc.stdout.close()  # like head -1
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 0, err
    assert err == "finished\n"


def test_a_signal_ignored_on_entry_stays_ignored():
    """``nohup haco train`` ignores SIGHUP: the run must not stop on a hang-up."""
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with graceful_shutdown(defer=True) as shutdown:
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            shutdown.raise_if_requested()
            assert not shutdown.requested
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, previous)
