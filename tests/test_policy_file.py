"""Committed policies (``policy.msgpack``): round trip, size, ``haco eval --policy``, bad files."""

import json
import os
import re
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax import train_state as ts
from haco_jax.config import BCConfig, HACOConfig, SACConfig
from haco_jax.envs.observation import observation_dim
from haco_jax.evaluation.rollout import haco_policy
from haco_jax.runs.policy_file import PolicyFileError, load_policy, save_policy
from haco_jax.train_state import actor_module


def _trained_state(obs_dim=260, hidden=(16, 16), moved=True, config=None):
    """The acting part of a HACO train state (``actor.params``, ``config``, ``obs_dim``,
    ``act_dim``: what ``train_state.act`` reads), its actor moved away from the initialisation
    as training would. (``train_state.create`` compiles the critics too: seconds.)"""
    config = config or HACOConfig(hidden_sizes=hidden)
    params = actor_module(config, 2, jnp.float32).init(jax.random.PRNGKey(0), jnp.zeros((1, obs_dim)))
    if moved:
        rng = np.random.default_rng(1)
        params = jax.tree_util.tree_map(
            lambda x: (np.asarray(x) + 0.3 * rng.normal(size=x.shape)).astype(np.float32), params
        )
    return SimpleNamespace(actor=SimpleNamespace(params=params), config=config, obs_dim=obs_dim, act_dim=2)


def test_round_trip_gives_the_train_states_deterministic_actions(tmp_path):
    from haco_jax.envs import EnvConfig

    state = _trained_state()
    path = save_policy(str(tmp_path / "policy.msgpack"), state, "haco", EnvConfig(lidar_beams=240), {"env_steps": 123})
    policy = load_policy(path)
    assert (policy.obs_dim, policy.act_dim, policy.config.hidden_sizes) == (260, 2, (16, 16))
    assert policy.meta["method"] == "haco" and policy.meta["env_steps"] == 123
    assert policy.meta["env"]["lidar_beams"] == 240 and policy.meta["env"]["crash_terminates"] is False
    obs = np.random.default_rng(1).uniform(-1, 1, (32, 260)).astype(np.float32)
    key = jax.random.PRNGKey(5)
    a, _ = ts.act(state, obs, key, deterministic=True)
    b, _ = ts.act(policy, obs, key, deterministic=True)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(haco_policy(policy)(obs[0]), haco_policy(state)(obs[0]))
    # the parameters are the actor's, not a fresh initialisation
    fresh = _trained_state(moved=False)
    assert not np.array_equal(np.asarray(ts.act(fresh, obs, key, deterministic=True)[0]), np.asarray(a))
    for leaf in jax.tree_util.tree_leaves(policy.actor.params):
        assert leaf.dtype == np.float32


def test_sampled_policy_repeats_per_seed_and_is_the_actors_distribution():
    state = _trained_state(moved=False)  # std near 1: tanh does not saturate
    obs = np.random.default_rng(2).uniform(-1, 1, 260).astype(np.float32)
    mode = haco_policy(state)(obs)
    np.testing.assert_array_equal(mode, haco_policy(state)(obs))  # the mode takes no randomness
    tiled = np.tile(obs, (400, 1))  # 400 draws for the same state in one call
    first = haco_policy(state, deterministic=False, seed=4)
    draws = first(tiled)
    assert not np.array_equal(first(tiled), draws)  # the stream moves on from call to call
    np.testing.assert_array_equal(haco_policy(state, deterministic=False, seed=4)(tiled), draws)  # one per call
    assert not np.array_equal(haco_policy(state, deterministic=False, seed=5)(tiled), draws)
    assert len({tuple(d) for d in draws}) == 400 and np.all(np.abs(draws) < 1)
    # the draws are tanh of the actor's Gaussian: their atanh has its mean and std
    mean, log_std = actor_module(state.config, 2, jnp.float32).apply(state.actor.params, obs[None])
    pre_tanh = np.arctanh(np.clip(draws.astype(np.float64), -1 + 1e-7, 1 - 1e-7))
    std = np.exp(np.asarray(log_std[0], np.float64))
    assert np.all(np.abs(pre_tanh.mean(0) - np.asarray(mean[0])) < 4 * std / np.sqrt(400)), pre_tanh.mean(0)
    np.testing.assert_allclose(pre_tanh.std(0), std, rtol=0.15)
    np.testing.assert_allclose(mode, np.tanh(np.asarray(mean[0])), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("config", [HACOConfig(), SACConfig(), BCConfig()], ids=["haco", "sac", "bc"])
def test_default_actor_file_is_under_1_mb(tmp_path, config):
    path = save_policy(str(tmp_path / "p.msgpack"), _trained_state(config=config), "x")
    assert 400_000 < os.path.getsize(path) < 1_000_000
    assert load_policy(path).config.hidden_sizes == (256, 256)


def test_bad_files_give_one_clear_error(tmp_path):
    good = save_policy(str(tmp_path / "good.msgpack"), _trained_state(moved=False), "haco")
    data = open(good, "rb").read()
    cases = {
        "missing": (str(tmp_path / "nope.msgpack"), None, "no such policy file"),
        "garbage": (str(tmp_path / "garbage.msgpack"), b"\x00not a policy\xff" * 10, "cannot decode"),
        "truncated": (str(tmp_path / "trunc.msgpack"), data[: len(data) // 2], "cannot decode"),
        "empty": (str(tmp_path / "empty.msgpack"), b"", "cannot decode"),
    }
    from flax import serialization

    other = serialization.msgpack_serialize({"params": {"w": np.zeros(3, np.float32)}})
    cases["not a policy"] = (str(tmp_path / "other.msgpack"), other, "no 'haco-policy' header")
    restored = serialization.msgpack_restore(data)
    restored["meta"]["obs_dim"] = 99
    cases["wrong sizes"] = (
        str(tmp_path / "sizes.msgpack"),
        serialization.msgpack_serialize(restored),
        "do not fit a [16, 16] actor for 99 observations",
    )
    del restored["meta"]["hidden_sizes"]
    cases["no sizes"] = (
        str(tmp_path / "meta.msgpack"),
        serialization.msgpack_serialize(restored),
        "incomplete metadata",
    )
    for name, (path, content, message) in cases.items():
        if content is not None:
            with open(path, "wb") as f:
                f.write(content)
        with pytest.raises(PolicyFileError, match=re.escape(message)) as err:
            load_policy(path)
        assert "\n" not in str(err.value), name


def test_cli_eval_policy_and_its_errors(tmp_path, capsys):
    from haco_jax.cli import main

    state = _trained_state(obs_dim=observation_dim(16))
    from haco_jax.envs import EnvConfig

    env = EnvConfig(lidar_beams=16, horizon=60)
    path = save_policy(str(tmp_path / "policy.msgpack"), state, "sac-rs", env)
    out = tmp_path / "m.json"
    assert main(["eval", "--policy", path, "--scene-seeds", "100001,3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert '"safe_success_rate"' in printed and '"collisions_per_episode"' in printed
    result = json.loads(out.read_text())
    assert result["episodes"] == 2 and result["method"] == "sac-rs" and result["scene_seeds"] == [100001, 3]
    assert all(e["length"] <= 60 for e in result["episodes_detail"])  # the stored env settings (horizon)
    # the same episodes as the train state's deterministic policy
    from haco_jax.envs import make_env
    from haco_jax.evaluation.rollout import evaluate

    direct = evaluate(haco_policy(state), make_env(env.replace(split="test", scene_seeds=(100001, 3))), 2)
    assert result["episodes_detail"] == json.loads(json.dumps(direct["episodes_detail"]))
    # default split / output path, and the env flags override the stored settings
    assert main(["eval", "--policy", path, "--episodes", "1", "--env.crash_terminates", "true"]) == 0
    default = json.loads((tmp_path / "eval_policy_test.json").read_text())
    assert default["split"] == "test" and default["crash_terminates"] is True
    assert default["episodes_detail"][0]["scene_seed"] == EnvConfig(split="test").seeds[0]
    # --stochastic: sampled actions, repeatable per --eval-seed, written to its own default file
    one = ["eval", "--policy", path, "--scene-seeds", "100001", "--stochastic", "--eval-seed", "3"]
    assert main(one) == 0 and main([*one, "--out", str(tmp_path / "again.json")]) == 0
    sampled = json.loads((tmp_path / "eval_policy_seeds_stochastic3.json").read_text())
    assert sampled["actions"] == "sampled" and sampled["eval_seed"] == 3 and result["actions"] == "mode"
    assert sampled["episodes_detail"] == json.loads((tmp_path / "again.json").read_text())["episodes_detail"]
    assert sampled["episodes_detail"][0]["return"] != result["episodes_detail"][0]["return"]
    capsys.readouterr()
    # errors: one line each
    (tmp_path / "bad.msgpack").write_bytes(b"junk")
    for argv, message in (
        (["eval", "--policy", str(tmp_path / "bad.msgpack")], "not a usable policy file"),
        (["eval", "--policy", str(tmp_path / "none.msgpack")], "no such policy file"),
        (["eval", "--policy", path, "--env.lidar_beams", "32"], f"takes {observation_dim(16)} observations"),
        (["eval", "--policy", path, "--eval-seed", "2"], "give --stochastic with it"),
        (["eval", "--policy", path, "--stochastic", "--eval-seed", "-1"], "--eval-seed must be >= 0"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err, err


def test_a_committed_v1_policy_still_evaluates(tmp_path):
    """Policies written before observation v2 record no ``observation`` / ``vehicle``: they
    evaluate on the v1 layout they were trained on (``EnvConfig.LEGACY_DEFAULTS``)."""
    from haco_jax.cli import main
    from haco_jax.runs.policy_file import stored_env_config

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.path.join(root, "results", "paper-protocol", "main", "runs", "haco-s0", "policy.msgpack")
    policy = load_policy(path)
    assert "observation" not in policy.meta["env"]
    env = stored_env_config(policy)
    assert (env.observation, env.vehicle, policy.obs_dim) == ("v1", "v1", 260)
    out = tmp_path / "m.json"
    assert main(["eval", "--policy", path, "--episodes", "1", "--env.horizon", "30", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["episodes"] == 1
