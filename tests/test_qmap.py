"""The proxy-Q / Q_int maps over the action square (haco_jax/evaluation/qmap.py, ``haco plot --q-map``)."""

import os

import chex
import jax
import numpy as np
import pytest

from haco_jax.config import HACOConfig
from haco_jax.evaluation import qmap
from haco_jax.human import ScriptedGate
from haco_jax.learners.haco import create
from haco_jax.runs import restore
from tests.tiny_env import TinyDriveEnv

CONFIG = HACOConfig(hidden_sizes=(16, 16), matmul_dtype="float32")


def _state(obs_dim=3, seed=0):
    return create(CONFIG, obs_dim, 2, seed=seed)


def test_action_grid_spans_the_square():
    grid = qmap.action_grid(5)
    chex.assert_shape(grid, (5, 5, 2))
    np.testing.assert_allclose(grid[0, 0], [-1, -1])
    np.testing.assert_allclose(grid[4, 0], [1, -1])  # axis 0: acceleration
    np.testing.assert_allclose(grid[0, 4], [-1, 1])  # axis 1: steering
    with pytest.raises(ValueError):
        qmap.action_grid(1)


def test_q_maps_have_the_grid_shape_and_the_critics_values():
    state = _state()
    obs = np.random.default_rng(0).normal(size=(3, 3)).astype(np.float32)
    maps = qmap.q_maps(state, obs, n=7)
    chex.assert_shape([maps.proxy_q, maps.q_int], (3, 7, 7))
    chex.assert_shape([maps.accel, maps.steer], (7,))
    # one cell against the critics applied directly: min over the twin proxy Q, Q_int's aggregation (min)
    from haco_jax.networks import CriticEnsemble

    apply = jax.jit(CriticEnsemble(CONFIG.hidden_sizes, num_members=2).apply)
    action = np.array([[maps.accel[5], maps.steer[1]]], np.float32)
    for k in range(3):
        q = np.asarray(apply(state.proxy_q.params, obs[k : k + 1], action))
        qc = np.asarray(apply(state.int_q.params, obs[k : k + 1], action))
        np.testing.assert_allclose(maps.proxy_q[k, 5, 1], q.min(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(maps.q_int[k, 5, 1], qc.min(), rtol=1e-5, atol=1e-6)
    assert np.ptp(maps.proxy_q[0]) > 0  # the map varies over the actions


def test_pick_states_mixes_takeover_and_agent_steps():
    takeover = np.zeros(20, bool)
    takeover[[3, 4, 5, 12]] = True
    picked = qmap.pick_states(takeover, 4)
    assert list(picked) == sorted(picked) and len(set(picked)) == 4
    assert takeover[picked].sum() == 2
    assert len(set(qmap.pick_states(np.ones(5, bool), 3))) == 3  # no agent steps: takeovers only
    with pytest.raises(ValueError):
        qmap.pick_states(takeover, 21)


def test_q_map_figure_is_written_for_any_haco_state(tmp_path):
    state = _state()
    gate = ScriptedGate({1, 2, 3}, human_action=np.array([0.5, -0.5], np.float32), per_episode=True)
    out = str(tmp_path / "figs" / "qmap.png")
    result = qmap.q_map_figure(state, TinyDriveEnv(8), gate, out, k=4, n=9, title="tiny")
    assert os.path.getsize(out) > 10_000
    states = result["states"]
    chex.assert_shape(result["maps"].proxy_q, (4, 9, 9))
    assert result["episode_steps"] == 8 and states["takeover"].sum() == 2
    np.testing.assert_allclose(states["human_action"][states["takeover"]], [[0.5, -0.5]] * 2)
    # the agent's action is the deterministic policy's
    from haco_jax.evaluation.rollout import haco_policy

    np.testing.assert_allclose(states["agent_action"][0], haco_policy(state)(states["obs"][0]), atol=1e-6)


def test_parameters_of_an_earlier_checkpoint_layout(tmp_path):
    """A ``state`` item without manifest and with the critic targets beside the critics."""
    import orbax.checkpoint as ocp

    trained, template = _state(seed=1), _state(seed=2)

    def entry(ts):
        return {"params": ts.params, "opt_state": ts.opt_state}

    raw = {name: entry(getattr(trained, name)) for name in ("actor", "proxy_q", "int_q", "temperature")}
    raw.update(step=trained.step, rng=trained.rng)
    for name in ("proxy_q", "int_q"):
        raw[f"{name}_target"] = {"params": getattr(trained, name).target_params}
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(str(tmp_path / "7" / "state"), raw)
    state = restore.parameters_from_state_item(template, str(tmp_path / "7"))
    for name in ("actor", "proxy_q", "int_q", "temperature"):
        chex.assert_trees_all_equal(getattr(state, name).params, getattr(trained, name).params)
    raw["proxy_q"]["params"] = jax.tree_util.tree_map(lambda x: x[..., :1], raw["proxy_q"]["params"])
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(str(tmp_path / "8" / "state"), raw)
    with pytest.raises(ValueError, match="proxy_q"):
        restore.parameters_from_state_item(template, str(tmp_path / "8"))


def test_cli_q_map_errors_are_one_line(tmp_path, capsys):
    import json

    from haco_jax.cli import main
    from haco_jax.config import ExperimentConfig

    sac = tmp_path / "sac"
    sac.mkdir()
    (sac / "config.json").write_text(json.dumps(ExperimentConfig.for_method("sac-rs").to_dict()))
    haco = tmp_path / "haco"
    (haco / "checkpoints").mkdir(parents=True)
    (haco / "config.json").write_text(json.dumps(ExperimentConfig().to_dict()))
    for argv, message in (
        (["plot"], "RUN_DIR or --q-map"),
        (["plot", "--q-map", str(sac)], "sac-rs run"),
        (["plot", "--q-map", str(tmp_path / "nothing")], "neither a run folder"),
        (["plot", "--q-map", str(haco), "--states", "0"], "--states"),
        (["plot", "--q-map", str(haco)], "checkpoint"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err, (argv, err)
