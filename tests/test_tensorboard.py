"""Per-update TensorBoard diagnostics (haco_jax/training/tb_updates.py, ``--run.tb_update_every``)."""

import dataclasses
import glob
import os
import struct

import pytest

from haco_jax.config import ExperimentConfig, HACOConfig, RunConfig
from haco_jax.training import tb_updates
from tests.run_helpers import scripted_trainer


def read_scalars(run_dir) -> dict:
    """``{tag: [(step, value), ...]}`` of every TensorBoard event file under ``<run_dir>/tb`` (the
    TFRecord framing: length (uint64), its CRC, the ``Event`` proto, its CRC)."""
    from tensorboardX.proto import event_pb2

    scalars: dict = {}
    for path in sorted(glob.glob(os.path.join(run_dir, "tb", "events.out.tfevents.*"))):
        with open(path, "rb") as f:
            data = f.read()
        pos = 0
        while pos < len(data):
            (length,) = struct.unpack("<Q", data[pos : pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + length])
            pos += 12 + length + 4
            for value in event.summary.value:
                scalars.setdefault(value.tag, []).append((event.step, value.simple_value))
    return scalars


def _config(tmp_path, every, steps=230, grad_clip=10.0):
    haco = HACOConfig(hidden_sizes=(16, 16), batch_size=16, learning_starts=50, update_block=5,
                      grad_clip_norm=grad_clip, matmul_dtype="float32")  # fmt: skip
    run = RunConfig(name=f"tb{every}", run_root=str(tmp_path), total_steps=steps, eval_every=0, final_eval_episodes=0,
                    checkpoint_every=0, progress=False, tensorboard=True, tb_update_every=every)  # fmt: skip
    return ExperimentConfig(haco=haco, run=run)


def _run(cfg):
    trainer = scripted_trainer(cfg)
    try:
        trainer.run()
    finally:
        trainer.close()
    return trainer


def test_due_crosses_multiples():
    assert tb_updates.due(50, 45, 50) and tb_updates.due(50, 49, 74) and tb_updates.due(50, 99, 100)
    assert not tb_updates.due(50, 50, 75) and not tb_updates.due(0, 0, 10**6)


def test_per_update_diagnostics_are_written_at_the_rate(tmp_path):
    trainer = _run(_config(tmp_path, every=50))
    updates = trainer.counters.updates
    assert updates == 230 - 50 + 1 - (230 - 49) % 5  # blocks of 5 from env step 50
    scalars = read_scalars(trainer.run_dir.path)
    expected_steps = [u for u in range(5, updates + 1, 5) if u // 50 > (u - 5) // 50]
    for tag in ("update/proxy_q/q_behavior", "update/proxy_q/target", "update/policy/q", "update/int_q/q_agent",
                "update/int_q/target", "update/alpha/value", "update/takeover_fraction", "update/grad_norm/actor",
                "update/grad_norm/proxy_q", "update/grad_norm/int_q", "update/env_steps"):  # fmt: skip
        assert [s for s, _ in scalars[tag]] == expected_steps, tag
    # the batch's takeover fraction: half of each batch from takeover rows (the scripted human took over)
    assert all(0.0 < v <= 1.0 for _, v in scalars["update/takeover_fraction"])
    assert all(v > 0 for _, v in scalars["update/grad_norm/actor"])
    # Q_int next to its Monte-Carlo target on the episodes since the last write (7-step episodes)
    for tag in ("update_int_q/q_int_all_agg", "update_int_q/mc_int_cost_all", "update_int_q/int_diag_episodes"):
        assert [s for s, _ in scalars[tag]] == expected_steps, tag
    assert all(v >= 1 for _, v in scalars["update_int_q/int_diag_episodes"])
    # the per-episode rows are still there
    assert "train/takeover_rate" in scalars


def test_rate_zero_writes_no_update_tags(tmp_path):
    trainer = _run(_config(tmp_path, every=0, steps=120))
    scalars = read_scalars(trainer.run_dir.path)
    assert "train/takeover_rate" in scalars
    assert not [t for t in scalars if t.startswith(("update/", "update_int_q/"))]


def test_rate_is_a_validated_run_flag():
    from haco_jax.cli import build_parser
    from haco_jax.config.flags import config_from_args

    args = build_parser().parse_args(["train", "--run.tb_update_every", "0"])
    assert config_from_args(args).run.tb_update_every == 0
    assert RunConfig().tb_update_every == 1000
    with pytest.raises(ValueError, match="tb_update_every"):
        dataclasses.replace(RunConfig(), tb_update_every=-1)
