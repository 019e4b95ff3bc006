import json
import os
import shutil

import jax
import numpy as np

from haco_jax.config import HACOConfig
from haco_jax.learners import haco as haco_learner
from haco_jax.runs import checkpoint_io
from haco_jax.runs.checkpoint import Checkpointer
from tests.conftest import make_batch

OBS, ACT, B = 7, 2, 16
CONFIG = HACOConfig(hidden_sizes=(16, 16), batch_size=B)


def leaves_equal(a, b):
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b))
    )


def test_round_trip_keeps_last_n_and_continues_bit_identically(tmp_path, rng):
    batches = [make_batch(rng, B, OBS, ACT) for _ in range(4)]
    state = haco_learner.create(CONFIG, OBS, ACT, seed=0)
    ckpt = Checkpointer(tmp_path / "ckpt", max_to_keep=2)
    for i in range(2):
        state, _ = haco_learner.update(state, batches[i])
        ckpt.save(i + 1, state, {"env_steps": 10 * (i + 1), "note": "x"})
    ckpt.save(3, state, {"env_steps": 30})
    assert ckpt.steps() == [2, 3] and ckpt.latest_step() == 3

    template = haco_learner.create(CONFIG, OBS, ACT, seed=99)  # different values, same structure
    restored, counters, arrays = ckpt.restore(template)
    assert arrays == {}
    assert counters == {"env_steps": 30}
    assert isinstance(restored, haco_learner.HACOState) and restored.config == CONFIG
    assert leaves_equal(restored, state)
    assert int(restored.step) == 2

    a, b = state, restored
    for batch in batches[2:]:
        a, _ = haco_learner.update(a, batch)
        b, _ = haco_learner.update(b, batch)
    assert leaves_equal(a, b)

    older, counters, _ = ckpt.restore(template, step=2)
    assert counters["env_steps"] == 20 and leaves_equal(older, state)
    ckpt.close()


FIXTURE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fixtures", "checkpoint_pre_split")


def test_restores_a_checkpoint_written_before_the_checkpoint_io_split(tmp_path):
    """``tests/fixtures/checkpoint_pre_split`` was saved by the code before the ``arrays`` handler
    moved to ``haco_jax.runs.checkpoint_io``; its ``_CHECKPOINT_METADATA`` names the handler
    ``haco_jax.checkpoint._ArraysHandler`` (the module's name before ``runs/``). It restores (orbax
    finds the handler by that type string in its registry, not by importing it), and new
    checkpoints name the same type string."""
    directory = tmp_path / "ck"
    shutil.copytree(FIXTURE, directory)
    old_name = json.loads((directory / "5" / "_CHECKPOINT_METADATA").read_text())["item_handlers"]["arrays"]
    assert old_name == "haco_jax.checkpoint._ArraysHandler"
    assert checkpoint_io.ArraysHandler.typestr() == old_name

    template = {"b": np.zeros(3, np.float32), "w": np.zeros((2, 3), np.float32)}
    ckpt = Checkpointer(directory)
    step, state, counters, arrays = ckpt.restore_latest(template)
    assert step == 5 and counters == {"step": 5}
    assert np.array_equal(state["w"], np.arange(6, dtype=np.float32).reshape(2, 3))
    assert np.array_equal(state["b"], np.ones(3, np.float32))
    assert sorted(arrays) == ["buffer/obs", "n"] and int(arrays["n"]) == 3
    assert np.array_equal(arrays["buffer/obs"], np.arange(12, dtype=np.float32).reshape(4, 3))

    ckpt.save(6, state, counters, arrays)  # the current code writes the same handler name
    new_meta = json.loads((directory / "6" / "_CHECKPOINT_METADATA").read_text())
    assert new_meta["item_handlers"]["arrays"] == old_name
    ckpt.close()
