"""Checkpoints are complete or absent: corrupt newest -> fallback with one warning line, all
corrupt -> one-line CheckpointError, other network shapes -> CheckpointMismatchError naming the
leaf, kill -9 at every phase of a save -> an intact checkpoint is still restored."""

import os
import signal
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from haco_jax.buffer import ReplayBuffer
from haco_jax.config import HACOConfig
from haco_jax.learners import haco as haco_learner
from haco_jax.runs.checkpoint import Checkpointer, CheckpointError, CheckpointMismatchError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def small_state(k: int) -> dict:
    return {"w": np.full((3, 2), float(k), np.float32), "inner": {"b": np.arange(4, dtype=np.float32) + k}}


def small_arrays(k: int) -> dict:
    return {"buffer/obs": np.full((5, 3), float(k), np.float32), "buffer/size": np.asarray(5 + k, np.int64)}


def save_two(directory) -> Checkpointer:
    ckpt = Checkpointer(directory, max_to_keep=3)
    for k in (1, 2):
        ckpt.save(k, small_state(k), {"step": k}, small_arrays(k))
    return ckpt


def assert_is_step(result, k):
    step, state, meta, arrays = result
    assert step == k and meta == {"step": k}
    assert all(
        np.array_equal(np.asarray(a), b)
        for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(small_state(k)))
    )
    assert set(arrays) == set(small_arrays(k))
    assert all(np.array_equal(arrays[n], v) for n, v in small_arrays(k).items())


def one_file(folder, sub):
    """Some file under ``<folder>/<sub>`` (the largest, so it holds data)."""
    found = [os.path.join(r, f) for r, _, fs in os.walk(os.path.join(folder, sub)) for f in fs]
    found = [p for p in found if not p.endswith("commit_success.txt")]
    return max(found, key=os.path.getsize)


DAMAGE = {
    "truncate-state-data": lambda d: _truncate(one_file(d, "state/d")),
    "truncate-state-manifest": lambda d: _truncate(os.path.join(d, "state", "manifest.ocdbt")),
    "garble-state-data": lambda d: _garble(one_file(d, "state/d")),
    "truncate-array": lambda d: _truncate(os.path.join(d, "arrays", "0000.npy")),
    "garble-array": lambda d: _garble(os.path.join(d, "arrays", "0000.npy")),
    "garble-meta-json": lambda d: _write(os.path.join(d, "meta", "metadata"), "{not json"),
    "garble-manifest-json": lambda d: _write(os.path.join(d, "manifest", "metadata"), '{"form'),
    "garble-array-index": lambda d: _write(os.path.join(d, "arrays", "index.json"), "[1, 2"),
    "delete-state-folder": lambda d: _rmtree(os.path.join(d, "state")),
    "delete-state-data": lambda d: os.remove(one_file(d, "state/d")),
    "delete-array": lambda d: os.remove(os.path.join(d, "arrays", "0001.npy")),
    "delete-manifest": lambda d: os.remove(os.path.join(d, "manifest", "metadata")),
    "delete-meta": lambda d: os.remove(os.path.join(d, "meta", "metadata")),
}


def _truncate(path):
    with open(path, "r+b") as f:
        f.truncate(max(os.path.getsize(path) // 2, 1) - 1)


def _garble(path):
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.seek(size - 8)
        f.write(b"\x13\x37" * 4)


def _write(path, text):
    with open(path, "w") as f:
        f.write(text)


def _rmtree(path):
    import shutil

    shutil.rmtree(path)


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_damaged_newest_falls_back_with_one_warning(tmp_path, capsys, damage):
    ckpt = save_two(tmp_path / "ck")
    DAMAGE[damage](os.path.join(ckpt.directory, "2"))
    capsys.readouterr()
    fresh = Checkpointer(tmp_path / "ck", max_to_keep=3)
    assert_is_step(fresh.restore_latest(small_state(0)), 1)
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1, err
    assert warnings[0].startswith("warning: checkpoint 2 is unreadable (") and warnings[0].endswith("); using 1")
    with pytest.raises(CheckpointError):
        fresh.restore(small_state(0), 2)
    fresh.close()
    ckpt.close()


def test_fallback_sets_the_corrupt_step_aside_and_saving_goes_on(tmp_path, capsys):
    ckpt = save_two(tmp_path / "ck")
    DAMAGE["truncate-array"](os.path.join(ckpt.directory, "2"))
    reader = Checkpointer(tmp_path / "ck", writer=False)  # a reader renames nothing
    assert reader.restore_latest(small_state(0))[0] == 1 and reader.steps() == [1, 2]
    fresh = Checkpointer(tmp_path / "ck", max_to_keep=3)
    assert fresh.restore_latest(small_state(0))[0] == 1
    assert fresh.steps() == [1] and os.path.isdir(os.path.join(fresh.directory, "corrupt-2"))
    fresh.save(2, small_state(2), {"step": 2}, small_arrays(2))
    capsys.readouterr()
    assert_is_step(Checkpointer(tmp_path / "ck").restore_latest(small_state(0)), 2)
    assert "warning" not in capsys.readouterr().err
    ckpt.close()


def test_all_corrupt_raises_one_line(tmp_path, capsys):
    ckpt = save_two(tmp_path / "ck")
    DAMAGE["truncate-array"](os.path.join(ckpt.directory, "2"))
    DAMAGE["garble-manifest-json"](os.path.join(ckpt.directory, "1"))
    with pytest.raises(CheckpointError) as info:
        Checkpointer(tmp_path / "ck").restore_latest(small_state(0))
    message = str(info.value)
    assert "\n" not in message and message.startswith("no intact checkpoint under ")
    assert "2: " in message and "1: " in message
    assert not isinstance(info.value, CheckpointMismatchError)
    assert isinstance(info.value, RuntimeError)
    ckpt.close()


def test_no_checkpoint_raises_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint under"):
        Checkpointer(tmp_path / "empty").restore_latest(small_state(0))


def test_other_network_shape_raises_mismatch_naming_the_leaf(tmp_path):
    big = HACOConfig(hidden_sizes=(16, 16), batch_size=4)
    small = HACOConfig(hidden_sizes=(8, 8), batch_size=4)
    ckpt = Checkpointer(tmp_path / "ck")
    ckpt.save(1, haco_learner.create(big, 5, 2, seed=0), {"step": 1})
    ckpt.save(2, haco_learner.create(big, 5, 2, seed=1), {"step": 2})
    with pytest.raises(CheckpointMismatchError) as info:
        ckpt.restore_latest(haco_learner.create(small, 5, 2, seed=0))
    message = str(info.value)
    assert "\n" not in message and "other network settings" in message
    assert "checkpoint 2 " in message  # the newest: no silent fallback
    assert "state.actor.params" in message and "has shape (16,) there, (8,) here" in message, message
    with pytest.raises(CheckpointMismatchError):  # another tree: a missing leaf
        ckpt.restore(small_state(0))
    ckpt.close()


def test_buffer_round_trips_through_checkpoint_arrays(tmp_path, rng):
    buffer = ReplayBuffer(10, 3, 2)
    from tests.conftest import make_batch

    rows = make_batch(rng, 13, 3, 2)
    buffer.add_batch({k: v for k, v in rows.items() if k in buffer.shapes})
    arrays = {**buffer.state_arrays(prefix="buffer/"), "prefetch": np.arange(6).reshape(2, 3)}
    ckpt = Checkpointer(tmp_path / "ck")
    ckpt.save(7, small_state(7), {"step": 7}, arrays)
    step, _, _, restored = Checkpointer(tmp_path / "ck").restore_latest(small_state(0))
    assert step == 7 and np.array_equal(restored["prefetch"], arrays["prefetch"])
    again = ReplayBuffer.from_state_arrays(restored, prefix="buffer/")
    assert (again.size, again.pointer, again.total_added, again.capacity) == (10, 3, 13, 10)
    for name in buffer.data:
        assert np.array_equal(again.data[name], buffer.data[name])
    ckpt.close()


# -- kill -9 during a save -------------------------------------------------------------------
KILLER = textwrap.dedent(
    """
    import os, sys
    import numpy as np
    from haco_jax.runs import checkpoint
    from haco_jax.runs import checkpoint_io
    from tests.test_checkpoint_safety import small_state, small_arrays

    directory, phase = sys.argv[1], sys.argv[2]
    ckpt = checkpoint.Checkpointer(directory, max_to_keep=3)
    ckpt.save(1, small_state(1), {"step": 1}, small_arrays(1))
    if phase == "replace_moved":  # re-saving a committed step
        ckpt.save(2, small_state(2), {"step": 2}, small_arrays(2))

    def die(name):
        if name == phase:
            os.kill(os.getpid(), 9)

    checkpoint_io._PHASE_HOOK = die
    if phase == "before_rename":  # every item written, commit_success.txt too, not renamed
        from orbax.checkpoint._src.path import async_path

        async def rename(src, dst):
            die("before_rename")

        async_path.rename = rename
    if phase == "replace_moved":
        ckpt.save(2, small_state(3), {"step": 3}, small_arrays(3))
    else:
        ckpt.save(2, small_state(2), {"step": 2}, small_arrays(2))
    print("not killed")
    """
)

PHASES = {  # phase -> the step a fresh Checkpointer must restore
    "begin": 1,
    "arrays_partial": 1,
    "arrays_written": 1,  # arrays on disk, state not yet written
    "before_rename": 1,
    "committed": 2,
    "replace_moved": 2,  # step 2 moved aside for a re-save: it is put back
}


@pytest.mark.parametrize("phase", sorted(PHASES))
def test_kill_at_each_phase_of_a_save_leaves_an_intact_checkpoint(tmp_path, phase):
    directory = str(tmp_path / "ck")
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", ""), "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, "-c", KILLER, directory, phase],
        cwd=REPO,
        env=env,
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    ckpt = Checkpointer(directory, max_to_keep=3)
    assert_is_step(ckpt.restore_latest(small_state(0)), PHASES[phase])
    assert not [n for n in os.listdir(directory) if "tmp" in n or n.endswith(".bak")]
    ckpt.save(2, small_state(2), {"step": 2}, small_arrays(2))  # and saving again works
    assert_is_step(ckpt.restore_latest(small_state(0)), 2)
    ckpt.close()


HOLDER = (
    "import sys, time; from haco_jax.runs.lock import RunLock; RunLock(sys.argv[1]).acquire(); "
    "print('held', flush=True); time.sleep(60)"
)


def test_no_tidying_while_another_process_holds_the_run(tmp_path):
    """``haco eval`` on a live run must not delete the trainer's in-progress tmp folder."""
    run_dir = tmp_path / "run"
    ckpt = save_two(run_dir / "checkpoints")
    in_progress = run_dir / "checkpoints" / "3.orbax-checkpoint-tmp"
    in_progress.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(run_dir)],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": REPO},
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        Checkpointer(run_dir / "checkpoints")
        assert in_progress.is_dir()
    finally:
        holder.kill()
        holder.wait()
    Checkpointer(run_dir / "checkpoints")  # the holder is gone: tidy up
    assert not in_progress.exists()
    ckpt.close()
