"""One writer per run folder: a second writer is refused, a dead writer's lock is taken over."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest

from haco_jax.runs.lock import RunLock, RunLockedError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SECOND_WRITER = textwrap.dedent(
    """
    import sys
    from haco_jax.runs.lock import RunLock, RunLockedError
    try:
        RunLock(sys.argv[1]).acquire()
    except RunLockedError as e:
        print("REFUSED", e)
    else:
        print("ACQUIRED")
    """
)


def run_second_writer(run_dir):
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run(
        [sys.executable, "-c", SECOND_WRITER, str(run_dir)],
        cwd=REPO,
        env=env,
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_second_writer_is_refused_and_release_removes_the_file(tmp_path):
    run_dir = tmp_path / "run"
    with RunLock(run_dir) as lock:
        assert lock.held
        info = json.loads((run_dir / ".lock").read_text())
        assert info["pid"] == os.getpid() and info["host"] == socket.gethostname() and info["started"]
        proc = run_second_writer(run_dir)
        out = proc.stdout.strip()
        assert out.startswith("REFUSED") and "\n" not in out, (out, proc.stderr)
        assert f"is in use by pid {os.getpid()} on host {socket.gethostname()} since " in out
        assert f"if that process is gone, delete {run_dir / '.lock'}" in out
        with pytest.raises(RunLockedError):  # another RunLock in this same process
            RunLock(run_dir).acquire()
    assert not (run_dir / ".lock").exists()
    lock.release()  # idempotent
    assert run_second_writer(run_dir).stdout.strip() == "ACQUIRED"


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_lock_of_a_dead_process_is_taken_over_with_one_warning(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    stale = {"pid": dead_pid(), "host": socket.gethostname(), "started": "2020-01-01T00:00:00"}
    (run_dir / ".lock").write_text(json.dumps(stale))
    with RunLock(run_dir):
        assert json.loads((run_dir / ".lock").read_text())["pid"] == os.getpid()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: taking over the stale lock")
    assert str(stale["pid"]) in err[0]
    assert not (run_dir / ".lock").exists()


def test_killed_holder_leaves_a_stale_lock_that_is_taken_over(tmp_path, capsys):
    run_dir = tmp_path / "run"
    proc = run_second_writer(run_dir)  # acquires and exits without releasing
    assert proc.stdout.strip() == "ACQUIRED"
    assert (run_dir / ".lock").exists()
    with RunLock(run_dir):
        pass
    assert "warning: taking over the stale lock" in capsys.readouterr().err


def test_lock_of_another_host_is_not_taken_over(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / ".lock").write_text(json.dumps({"pid": 1, "host": "elsewhere", "started": "T0"}))
    with pytest.raises(RunLockedError) as info:
        RunLock(run_dir).acquire()
    assert str(info.value) == (
        f"{run_dir} is in use by pid 1 on host elsewhere since T0; if that process is gone, delete {run_dir / '.lock'}"
    )


RACER = textwrap.dedent(
    """
    import os, sys, time
    from haco_jax.runs import lock as run_lock

    judge = run_lock.RunLock._is_stale

    def slow_judge(self, info):  # widen the window between judging the lock stale and taking it
        stale = judge(self, info)
        time.sleep(0.5)
        return stale

    run_lock.RunLock._is_stale = slow_judge
    run_dir, go = sys.argv[1], sys.argv[2]
    while not os.path.exists(go):
        time.sleep(0.001)
    try:
        lock = run_lock.RunLock(run_dir).acquire()
    except run_lock.RunLockedError:
        print("REFUSED", flush=True)
    else:
        print("ACQUIRED", flush=True)
        time.sleep(2.0)  # hold it while the others decide
        lock.release()
    """
)


def test_racing_takeovers_of_one_stale_lock_leave_exactly_one_holder(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # its pid is gone
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / ".lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": "x"}))
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    go = tmp_path / "go"
    command = [sys.executable, "-c", RACER, str(run_dir), str(go)]
    racers = [
        subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(3)
    ]
    go.write_text("")
    outcomes = sorted(r.communicate(timeout=120)[0].strip() for r in racers)
    assert outcomes == ["ACQUIRED", "REFUSED", "REFUSED"], outcomes
    assert not (run_dir / ".lock").exists()  # released by the one holder
