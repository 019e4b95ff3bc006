"""Intervention-Q diagnostics: MC discounted future cost, takeover starts, episode selection,
the Q_int summary, and the loop's evaluation record."""

import json
import os

import numpy as np
import pytest

from haco_jax.buffer import ReplayBuffer
from haco_jax.config import ExperimentConfig, HACOConfig, RunConfig
from haco_jax.evaluation import diagnostics as diag
from haco_jax.human import ScriptedGate
from haco_jax.learners import haco as haco_learner
from haco_jax.loop import Trainer
from tests import reference as ref
from tests.conftest import make_batch
from tests.tiny_env import TinyDriveEnv

OBS, ACT = 5, 2
PART_KEYS = ("member0", "member1", "min", "max", "agg")


def reference_future_cost(costs, ends, gamma):
    """G_t = sum_{k=t}^{e(t)} gamma^(k-t) C_k by the definition (float64 double loop)."""
    n = len(costs)
    out = np.zeros(n)
    for t in range(n):
        total, k = 0.0, t
        while k < n:
            total += gamma ** (k - t) * float(costs[k])
            if ends[k]:
                break
            k += 1
        out[t] = total
    return out


def test_discounted_future_cost_matches_the_definition(rng):
    n = 60
    costs = np.where(rng.random(n) < 0.2, rng.uniform(0, 2, n), 0.0).astype(np.float32)
    ends = np.zeros(n, bool)
    ends[[6, 7, 30, 41]] = True  # episodes of 7, 1, 23, 11 rows, then an unfinished one
    for gamma in (0.0, 0.5, 0.99, 1.0):
        got = diag.discounted_future_cost(costs, ends, gamma)
        assert got.dtype == np.float64 and got.shape == (n,)
        np.testing.assert_allclose(got, reference_future_cost(costs, ends, gamma), rtol=1e-12, atol=1e-12)
    # Costs never leak across an episode end.
    one = np.zeros(10, np.float32)
    one[5] = 1.0
    ends = np.zeros(10, bool)
    ends[4] = True
    got = diag.discounted_future_cost(one, ends, 0.5)
    np.testing.assert_allclose(got, [0, 0, 0, 0, 0, 1, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        diag.discounted_future_cost(one, ends[:-1], 0.5)
    with pytest.raises(ValueError, match="gamma"):
        diag.discounted_future_cost(one, ends, 1.5)


def test_takeover_starts_follow_the_gates_rule():
    # Episodes of 5 rows; takeover {0, 1} starts at an episode's first row, {3, 4, 5, 6} spans
    # an episode end (so row 5 starts anew), {12} is a one-step takeover.
    takeover = np.isin(np.arange(15), [0, 1, 3, 4, 5, 6, 12]).astype(np.float32)
    ends = np.isin(np.arange(15), [4, 9, 14])
    np.testing.assert_array_equal(np.flatnonzero(diag.takeover_starts(takeover, ends)), [0, 3, 5, 12])


def fill(buffer, rng, lengths, unfinished=0, truncate_every=2):
    """Append episodes with chained observations; returns the global index of each episode's last row."""
    last = []
    for e, length in enumerate(list(lengths) + [unfinished]):
        if not length:
            continue
        obs = rng.normal(size=(length + 1, OBS)).astype(np.float32)
        rows = make_batch(rng, length, OBS, ACT)
        finished = e < len(lengths)
        end = np.zeros(length, np.float32)
        if finished:
            end[-1] = 1.0
        truncated = finished and e % truncate_every == 0
        rows.update(obs=obs[:-1], next_obs=obs[1:], terminated=end * (not truncated), truncated=end * truncated)
        buffer.add_batch(rows)
        if finished:
            last.append(buffer.total_added - 1)
    return last


def global_rows(buffer, idx):
    """Global indices of buffer indices (the buffer is assumed to have wrapped at most once)."""
    oldest = buffer.total_added - buffer.size
    return oldest + (np.asarray(idx) - oldest) % buffer.capacity


def test_recent_episode_indices_selects_whole_recent_episodes(rng):
    buffer = ReplayBuffer(100, OBS, ACT)
    last = fill(buffer, rng, [10, 20, 15, 30], unfinished=7)  # ends at 9, 29, 44, 74; 75-81 running
    idx = diag.recent_episode_indices(buffer, since_row=30)
    np.testing.assert_array_equal(idx, np.arange(30, 75))  # episodes ending at >= 30; not the running one
    np.testing.assert_array_equal(diag.recent_episode_indices(buffer, since_row=0), np.arange(75))
    np.testing.assert_array_equal(diag.recent_episode_indices(buffer, since_row=80), np.arange(45, 75))  # newest
    # max_rows: only the newest rows are examined; an episode starting before them is dropped.
    np.testing.assert_array_equal(diag.recent_episode_indices(buffer, 0, max_rows=60), np.arange(30, 75))
    assert last == [9, 29, 44, 74]
    # Ring wrap: 82 + 40 rows in a 100-row buffer; the oldest held episode is cut, so not selected.
    fill_more = fill(buffer, rng, [5, 35])  # the running 7-row segment is followed by a fresh episode
    assert fill_more == [86, 121]
    idx = diag.recent_episode_indices(buffer, since_row=0)
    rows = global_rows(buffer, idx)
    # Held: globals 22..121. The first held rows (22-29) belong to a cut episode; the 7-row
    # segment 75-81 never ended (its chain breaks), so only [30-44], [45-74], [82-86], [87-121].
    np.testing.assert_array_equal(rows, np.r_[30:75, 82:122])
    assert np.all(np.diff(rows) > 0)
    empty = ReplayBuffer(10, OBS, ACT)
    assert diag.recent_episode_indices(empty, 0).size == 0
    fill(empty, rng, [], unfinished=4)
    assert diag.recent_episode_indices(empty, 0).size == 0


@pytest.mark.parametrize("agg", ["min", "max"])
def test_intervention_q_diagnostics_on_a_tiny_state(rng, agg):
    config = HACOConfig(hidden_sizes=(16, 16), batch_size=8, matmul_dtype="float32", gamma=0.9, q_int_aggregation=agg)
    state = haco_learner.create(config, OBS, ACT, seed=2)
    buffer = ReplayBuffer(1000, OBS, ACT)
    fill(buffer, rng, [12, 9, 20])
    rows = buffer.gather(np.arange(buffer.size), diag.DIAGNOSTIC_FIELDS)
    ends = (rows["terminated"] > 0) | (rows["truncated"] > 0)
    start = diag.takeover_starts(rows["takeover"], ends)
    rows["intervention_cost"] = np.where(start, rng.uniform(0.1, 2, len(start)), 0.0).astype(np.float32)
    out = diag.intervention_q_diagnostics(state, rows)
    expected_keys = {
        "int_diag_rows",
        "int_diag_episodes",
        "int_diag_truncated_episodes",
        "int_diag_start_rows",
        "q_int_aggregation",
    }
    expected_keys |= {f"q_int_{p}_{k}" for p in ("start", "all") for k in PART_KEYS}
    expected_keys |= {"mc_int_cost_start", "mc_int_cost_all"}
    assert set(out) == expected_keys
    assert out["int_diag_rows"] == 41 and out["int_diag_episodes"] == 3 and out["int_diag_truncated_episodes"] == 2
    assert out["int_diag_start_rows"] == int(start.sum()) > 0
    assert out["q_int_aggregation"] == agg
    json.dumps(out)  # JSON-ready
    q = ref.critic_forward(state.int_q.params, rows["obs"], rows["agent_action"])  # (2, N) float64
    mc = reference_future_cost(rows["intervention_cost"], ends, 0.9)
    for part, mask in (("start", start), ("all", np.ones(len(start), bool))):
        values = {k: out[f"q_int_{part}_{k}"] for k in PART_KEYS}
        assert all(np.isfinite(v) for v in values.values())
        assert values["min"] <= min(values["member0"], values["member1"]) + 1e-7
        assert values["max"] >= max(values["member0"], values["member1"]) - 1e-7
        assert values["min"] <= values["agg"] <= values["max"]
        assert values["agg"] == values[agg]
        np.testing.assert_allclose(values["member0"], q[0][mask].mean(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(values["member1"], q[1][mask].mean(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(values["min"], q.min(0)[mask].mean(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(out[f"mc_int_cost_{part}"], mc[mask].mean(), rtol=1e-6)
    # No rows: counts 0, means None (JSON null).
    empty = diag.intervention_q_diagnostics(state, {k: v[:0] for k, v in rows.items()})
    assert empty["int_diag_rows"] == 0 and empty["q_int_all_agg"] is None and empty["mc_int_cost_start"] is None


class RecordingWriter:
    def __init__(self):
        self.scalars = []

    def add_scalar(self, tag, value, step):
        self.scalars.append((tag, float(value), step))

    def flush(self):
        pass

    def close(self):
        pass


def test_evaluation_records_the_intervention_q_diagnostics(tmp_path):
    run = RunConfig(
        name="diag",
        run_root=str(tmp_path),
        total_steps=15,
        eval_every=10,
        eval_episodes=1,
        final_eval_episodes=1,
        checkpoint_every=0,
        progress=False,
        tensorboard=False,
    )
    haco = HACOConfig(hidden_sizes=(16, 16), batch_size=8, learning_starts=4, update_block=1)
    gate = ScriptedGate({0, 1, 3, 4, 5, 6, 12}, human_action=np.array([0.5, -0.5], np.float32))
    trainer = Trainer(ExperimentConfig(haco=haco, run=run), env=TinyDriveEnv(5), eval_env=TinyDriveEnv(5), gate=gate)
    trainer.run_dir.tb = recorder = RecordingWriter()
    trainer.run()
    trainer.close()
    ev = json.load(open(os.path.join(trainer.run_dir.path, "eval.json")))
    periodic, final = ev["history"][0], ev["final"]
    # At step 10: the two episodes (rows 0-9) ended in the last 10 steps; starts at rows 0, 3, 5.
    assert (periodic["int_diag_rows"], periodic["int_diag_episodes"], periodic["int_diag_start_rows"]) == (10, 2, 3)
    # Final (step 15): episodes ending in the last 10 steps, rows 5-14; starts at 5 and 12.
    assert (final["int_diag_rows"], final["int_diag_episodes"], final["int_diag_start_rows"]) == (10, 2, 2)
    costs = trainer.learning.buffer.data["intervention_cost"][:15]
    ends = np.isin(np.arange(15), [4, 9, 14])
    mc = reference_future_cost(costs, ends, haco.gamma)
    np.testing.assert_allclose(periodic["mc_int_cost_start"], mc[[0, 3, 5]].mean(), rtol=1e-6)
    np.testing.assert_allclose(final["mc_int_cost_start"], mc[[5, 12]].mean(), rtol=1e-6)
    np.testing.assert_allclose(final["mc_int_cost_all"], mc[5:15].mean(), rtol=1e-6)
    assert periodic["q_int_aggregation"] == "min"
    assert periodic["q_int_start_min"] <= periodic["q_int_start_agg"] <= periodic["q_int_start_max"]
    tags = {tag for tag, _, _ in recorder.scalars}
    assert {"int_q_diag/q_int_start_agg", "int_q_diag/mc_int_cost_start", "final_int_q_diag/q_int_all_agg"} <= tags
    assert not any(tag.endswith("q_int_aggregation") for tag in tags)
