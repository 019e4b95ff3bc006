import numpy as np
import pytest

from haco_jax.buffer import FIELDS, ReplayBuffer
from tests.conftest import make_batch

OBS, ACT = 5, 2


def rows(rng, n, start=0):
    batch = make_batch(rng, n, OBS, ACT)
    batch["obs"][:, 0] = np.arange(start, start + n)  # row id to track order
    return batch


def test_add_one_and_many_and_wrap_around(rng):
    buf = ReplayBuffer(10, OBS, ACT)
    first = rows(rng, 1)
    buf.add(**{k: v[0] for k, v in first.items()})
    assert len(buf) == 1 and buf.pointer == 1
    buf.add_batch(rows(rng, 12, start=1))  # 13 rows into capacity 10
    assert len(buf) == 10 and buf.pointer == 3 and buf.total_added == 13
    ids = sorted(buf.data["obs"][:, 0].astype(int))
    assert ids == list(range(3, 13))  # the 3 oldest were overwritten
    assert buf.data["obs"][2, 0] == 12 and buf.data["obs"][3, 0] == 3


def test_oversized_add_batch_keeps_newest(rng):
    buf = ReplayBuffer(4, OBS, ACT)
    buf.add_batch(rows(rng, 9))
    assert len(buf) == 4 and buf.total_added == 9
    assert sorted(buf.data["obs"][:, 0].astype(int)) == [5, 6, 7, 8]


def test_sampling_fractions(rng):
    buf = ReplayBuffer(1000, OBS, ACT)
    batch = rows(rng, 1000)
    batch["takeover"] = (np.arange(1000) < 100).astype(np.float32)  # 10% takeover rows
    buf.add_batch(batch)
    sample = buf.sample(256, rng, takeover_fraction=0.5)
    assert sample["takeover"].sum() == 128
    uniform = [buf.sample(256, rng, 0.0)["takeover"].mean() for _ in range(50)]
    assert 0.07 < np.mean(uniform) < 0.13
    assert set(sample) == set(FIELDS)


def test_sampling_falls_back_when_one_side_is_empty(rng):
    buf = ReplayBuffer(100, OBS, ACT)
    only_agent = rows(rng, 20)
    only_agent["takeover"][:] = 0
    buf.add_batch(only_agent)
    assert buf.sample(64, rng, 0.5)["takeover"].sum() == 0
    few = rows(rng, 3)
    few["takeover"][:] = 1
    buf.add_batch(few)
    s = buf.sample(64, rng, 0.5)
    assert s["takeover"].sum() == 32  # the share, drawn with replacement from the 3 takeover rows
    assert set(s["obs"][s["takeover"] > 0, 0].astype(int)) <= set(few["obs"][:, 0].astype(int))
    only_takeover = ReplayBuffer(10, OBS, ACT)
    only_takeover.add_batch(few)
    assert only_takeover.sample(16, rng, 0.5)["takeover"].sum() == 16


def test_sample_many_shapes_and_empty_buffer(rng):
    buf = ReplayBuffer(50, OBS, ACT)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4, rng)
    buf.add_batch(rows(rng, 30))
    many = buf.sample_many(3, 8, rng, 0.5)
    assert many["obs"].shape == (3, 8, OBS) and many["takeover"].shape == (3, 8)


def test_save_load_round_trip(tmp_path, rng):
    buf = ReplayBuffer(16, OBS, ACT)
    buf.add_batch(rows(rng, 20))
    path = tmp_path / "sub" / "buffer.npz"
    buf.save(path)
    assert path.exists() and not list(path.parent.glob("*.tmp*"))
    loaded = ReplayBuffer.load(path)
    assert (loaded.size, loaded.pointer, loaded.total_added, loaded.capacity) == (
        buf.size,
        buf.pointer,
        buf.total_added,
        16,
    )
    for name in FIELDS:
        np.testing.assert_array_equal(loaded.data[name], buf.data[name])
    a = buf.sample(8, np.random.default_rng(0), 0.5)
    b = loaded.sample(8, np.random.default_rng(0), 0.5)
    for name in FIELDS:
        np.testing.assert_array_equal(a[name], b[name])


@pytest.mark.parametrize("field", ["obs", "agent_action", "takeover"])
def test_rejects_wrong_shapes(rng, field):
    buf = ReplayBuffer(8, OBS, ACT)
    row = {k: v[0] for k, v in rows(rng, 1).items()}
    row[field] = np.zeros(np.shape(row[field]) + (2,), np.float32)
    with pytest.raises(ValueError, match=field):
        buf.add(**row)


@pytest.mark.parametrize("field", ["next_obs", "intervention_cost", "reward"])
def test_rejects_non_finite_values(rng, field):
    buf = ReplayBuffer(8, OBS, ACT)
    batch = rows(rng, 4)
    batch[field] = batch[field].copy()
    batch[field].flat[1] = np.nan
    with pytest.raises(ValueError, match=field):
        buf.add_batch(batch)
    assert len(buf) == 0


def test_rejects_missing_and_unknown_fields(rng):
    buf = ReplayBuffer(8, OBS, ACT)
    row = {k: v[0] for k, v in rows(rng, 1).items()}
    with pytest.raises(ValueError, match="missing"):
        buf.add(**{k: v for k, v in row.items() if k != "truncated"})
    with pytest.raises(ValueError, match="unknown"):
        buf.add(**row, extra=np.zeros(()))
