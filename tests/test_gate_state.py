"""Gate state for resuming mid-episode: ``state_dict`` / ``load_state_dict``, ``replayable``,
and the ``NullGate`` (``GateConfig.kind == "none"``).

The resume property: a gate B built from the same config, given the JSON round trip of gate A's
``state_dict()`` taken right after A's ``reset(env)``, decides exactly as A does for the rest of
the episode (identical env copies, identical agent actions) and reports the same statistics.
"""

import json
import pickle

import numpy as np
import pytest

from haco_jax.human import (
    BehaviourHuman,
    GateConfig,
    HumanGate,
    NullGate,
    ScriptedGate,
    SimulatedHuman,
    make_gate,
)
from haco_jax.human.gate import STAT_KEYS, rng_state_from_json, rng_state_to_json

CASES = [
    ("behaviour", "frequent-short"),
    ("behaviour", "rare-long"),
    ("proposal", "frequent-short"),
    ("proposal", "rare-long"),
]
EPISODE_STEPS = 120
SEEDS = (11, 12, 13)  # episode seeds: two episodes before the snapshot, the third compared


def json_round_trip(state):
    return json.loads(json.dumps(state))


def assert_plain(obj, path="state"):
    """Only plain JSON values (no numpy scalars, bytes, pickles / long opaque strings)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            assert isinstance(k, str), f"{path}: key {k!r}"
            assert_plain(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            assert_plain(v, f"{path}[{i}]")
    elif isinstance(obj, str):
        assert len(obj) <= 64, f"{path}: a long string (a pickle?) of {len(obj)} chars"
    else:
        assert obj is None or type(obj) in (bool, int, float), f"{path}: {type(obj)}"


# ---------------------------------------------------------------- real env
@pytest.fixture(scope="module")
def env_factory():
    pytest.importorskip("haco_jax.envs.forecast")
    from haco_jax.envs import EnvConfig, make_env

    cfg = EnvConfig(horizon=EPISODE_STEPS, num_scenes_per_split=5)
    envs = []

    def make():
        env = make_env(cfg)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


def agent_actions(seed, n=EPISODE_STEPS):
    """A wobbly agent (slow weaving, noisy throttle, bursts of hard steering): takeovers happen."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    steer = 0.6 * np.sin(t / 6.0) + rng.normal(0, 0.3, n)
    steer[(t // 15) % 4 == 3] = 1.0
    accel = 0.3 + rng.normal(0, 0.4, n)
    return np.clip(np.stack([accel, steer], 1), -1, 1).astype(np.float32)


def run_episode(gate, env, seed, actions, reset=True):
    """Drive one episode (env reset with ``seed``); returns the decisions and observations."""
    obs, _ = env.reset(seed=seed)
    if reset:
        gate.reset(env)
    return drive(gate, env, obs, actions)


def drive(gate, env, obs, actions):
    decisions, observations = [], [obs]
    for a in actions:
        d = gate.step(obs, a, env)
        decisions.append(d)
        obs, _, term, trunc, _ = env.step(d.human_action if d.takeover else a)
        observations.append(obs)
        if term or trunc:
            break
    return decisions, observations


def stats(gate):
    return (
        {k: getattr(gate, k) for k in STAT_KEYS},
        gate.takeover_rate,
        gate.episode_takeover_rate,
        gate.episode_steps,
        gate.episode_takeover_steps,
        gate.episode_takeover_starts,
        gate.episode_cost,
    )


def assert_same_decisions(da, db):
    assert len(da) == len(db)
    for t, (x, y) in enumerate(zip(da, db)):
        assert (x.takeover, x.cost, x.takeover_start) == (y.takeover, y.cost, y.takeover_start), t
        assert np.array_equal(x.human_action, y.human_action), t
        assert x.info.get("reason") == y.info.get("reason"), t


@pytest.mark.parametrize("judge,style", CASES)
def test_resume_from_state_dict_decides_identically(env_factory, judge, style):
    cfg = GateConfig(judge=judge, style=style, seed=5, miss_probability=0.1)
    kwargs = {"cost_fn": "cosine", "seed": 7}
    env_a = env_factory()
    gate_a = make_gate(cfg, **kwargs)
    assert isinstance(gate_a, BehaviourHuman if judge == "behaviour" else SimulatedHuman)
    assert gate_a.replayable
    for i, seed in enumerate(SEEDS[:2]):
        run_episode(gate_a, env_a, seed, agent_actions(100 + i))
    assert gate_a.total_takeover_starts > 0

    # episode start: reset, snapshot
    obs_a, _ = env_a.reset(seed=SEEDS[2])
    gate_a.reset(env_a)
    state = json_round_trip(gate_a.state_dict())
    assert_plain(state)
    assert len(json.dumps(state)) < 4096
    assert state["gate"] == type(gate_a).__name__
    assert state["stats"]["episodes"] == 3 and state["stats"]["total_steps"] > 0

    # a fresh gate on an identical env copy
    env_b = env_factory()
    obs_b, _ = env_b.reset(seed=SEEDS[2])
    np.testing.assert_array_equal(obs_a, obs_b)
    gate_b = make_gate(cfg, **kwargs)
    gate_b.reset(env_b)
    gate_b.load_state_dict(state)
    assert stats(gate_b) == stats(gate_a)
    assert gate_b.state_dict() == state

    actions = agent_actions(200)
    da, oa = drive(gate_a, env_a, obs_a, actions)
    db, ob = drive(gate_b, env_b, obs_b, actions)
    assert any(d.takeover for d in da), "the compared episode should contain a takeover"
    assert_same_decisions(da, db)
    for x, y in zip(oa, ob):
        np.testing.assert_array_equal(x, y)
    assert stats(gate_b) == stats(gate_a)
    assert gate_b.trigger_counts == gate_a.trigger_counts
    assert gate_b.forecast_calls == gate_a.forecast_calls

    # the state matters: a fresh gate without it draws other noise
    env_c = env_factory()
    obs_c, _ = env_c.reset(seed=SEEDS[2])
    gate_c = make_gate(cfg, **kwargs)
    gate_c.reset(env_c)
    dc, _ = drive(gate_c, env_c, obs_c, actions[:5])
    assert not all(np.array_equal(x.human_action, y.human_action) for x, y in zip(da, dc))


def test_load_without_reset_and_pickling_still_work(env_factory):
    """``load_state_dict`` into a never-reset gate (the expert binds to the env lazily), and a
    loaded gate still pickles."""
    cfg = GateConfig(seed=2)
    env_a, env_b = env_factory(), env_factory()
    gate_a = make_gate(cfg)
    run_episode(gate_a, env_a, SEEDS[0], agent_actions(1))
    obs_a, _ = env_a.reset(seed=SEEDS[1])
    gate_a.reset(env_a)
    state = json_round_trip(gate_a.state_dict())

    obs_b, _ = env_b.reset(seed=SEEDS[1])
    gate_b = make_gate(cfg)
    gate_b.load_state_dict(state)  # no reset(env)
    gate_b = pickle.loads(pickle.dumps(gate_b))
    actions = agent_actions(2, n=60)
    da, _ = drive(gate_a, env_a, obs_a, actions)
    db, _ = drive(gate_b, env_b, obs_b, actions)
    assert_same_decisions(da, db)
    assert stats(gate_b) == stats(gate_a)


# ---------------------------------------------------------------- without an env
def test_state_dict_layout_and_errors():
    gate = SimulatedHuman(GateConfig(), expert=object(), forecast_fn=lambda e, a, h: (False, ""))
    state = gate.state_dict()
    assert set(state) == {"gate", "version", "stats", "seed", "rng", "forecast_calls", "trigger_counts"}
    assert set(state["stats"]) == set(STAT_KEYS)
    assert_plain(json_round_trip(state))

    with pytest.raises(ValueError, match="cannot be loaded"):
        ScriptedGate([]).load_state_dict(state)
    b = BehaviourHuman(
        GateConfig(), expert=object(), forecast_fn=lambda e, a, h: (False, ""), drift_fn=lambda e, h: False
    )
    with pytest.raises(ValueError, match="cannot be loaded"):
        b.load_state_dict(state)
    bad = dict(state)
    del bad["rng"]
    with pytest.raises(ValueError, match="missing"):
        gate.load_state_dict(bad)
    bad = dict(state, surprise=1)
    with pytest.raises(ValueError, match="unknown"):
        gate.load_state_dict(bad)
    with pytest.raises(ValueError, match="version"):
        gate.load_state_dict(dict(state, version=99))
    bs = b.state_dict()
    assert {"slow", "heading", "lane"} <= set(bs["trigger_counts"])


def test_rng_state_json_round_trip():
    rng = np.random.default_rng(123)
    rng.normal(size=7)
    state = json_round_trip(rng_state_to_json(rng))
    assert_plain(state)
    other = np.random.default_rng(0)
    rng_state_from_json(other, state)
    np.testing.assert_array_equal(rng.normal(size=5), other.normal(size=5))
    assert rng.integers(0, 10**9) == other.integers(0, 10**9)


def test_scripted_gate_state_resumes_the_global_schedule():
    a_h = np.array([1.0, 0.0], np.float32)
    a_n = np.array([0.5, 0.5], np.float32)

    def make():
        return ScriptedGate(range(3, 200, 7), human_action=a_h)

    gate_a = make()
    for _ in range(2):
        gate_a.reset(None)
        for _ in range(10):
            gate_a.step(None, a_n)
    gate_a.reset(None)
    state = json_round_trip(gate_a.state_dict())
    assert state["t_global"] == 20 and len(json.dumps(state)) < 4096
    assert_plain(state)
    gate_b = make()
    gate_b.reset(None)
    gate_b.load_state_dict(state)
    da = [gate_a.step(None, a_n) for _ in range(15)]
    db = [gate_b.step(None, a_n) for _ in range(15)]
    assert any(d.takeover for d in da)
    assert_same_decisions(da, db)
    assert stats(gate_a) == stats(gate_b)
    # without the state the schedule restarts at t = 0
    gate_c = make()
    gate_c.reset(None)
    assert [d.takeover for d in da] != [gate_c.step(None, a_n).takeover for _ in range(15)]


def test_load_state_dict_clears_episode_state():
    gate = ScriptedGate(range(100), human_action=[1.0, 0.0], per_episode=True)
    gate.reset(None)
    state = gate.state_dict()
    for _ in range(4):
        gate.step(None, [0.5, 0.5])
    assert gate.previous_takeover and gate.episode_steps == 4
    gate.load_state_dict(state)
    assert not gate.previous_takeover and gate.episode_steps == 0 and gate.total_steps == 0
    d = gate.step(None, [0.5, 0.5])
    assert d.takeover_start and d.info["t"] == 0


# ---------------------------------------------------------------- NullGate, replayable flags
def test_null_gate_from_make_gate():
    cfg = GateConfig(kind="none")
    assert GateConfig.from_dict(cfg.to_dict()) == cfg
    gate = make_gate(cfg, cost_fn="constant", seed=3)
    assert isinstance(gate, NullGate) and isinstance(gate, HumanGate)
    assert gate.replayable and gate.config is cfg
    gate.reset(None)
    for a in ([1.0, 1.0], [-0.3, 0.2], [0.0, 0.0]):
        d = gate.step(np.zeros(5), a, None)
        assert d.takeover is False and d.takeover_start is False and d.cost == 0.0
        assert d.human_action.dtype == np.float32
        np.testing.assert_array_equal(d.human_action, np.zeros(2, np.float32))
    assert gate.total_steps == 3 and gate.takeover_rate == 0.0 and gate.total_cost == 0.0
    gate.reset(None)
    state = json_round_trip(gate.state_dict())
    assert set(state) == {"gate", "version", "stats"}
    assert state["stats"]["total_steps"] == 3 and state["stats"]["episodes"] == 2
    other = NullGate()
    other.load_state_dict(state)
    assert stats(other) == stats(gate)
    assert pickle.loads(pickle.dumps(gate)).total_steps == 3


def test_unknown_kind_still_rejected():
    with pytest.raises(ValueError, match="kind"):
        GateConfig(kind="nobody")


def test_device_gates_are_not_replayable():
    pytest.importorskip("pygame")
    from haco_jax.human.joystick import JoystickGate
    from haco_jax.human.keyboard import KeyboardGate

    assert KeyboardGate.replayable is False and JoystickGate.replayable is False
    assert SimulatedHuman.replayable and BehaviourHuman.replayable and ScriptedGate.replayable
    gate = KeyboardGate(GateConfig(kind="keyboard"))
    gate.reset(None)
    gate.step(None, [0.1, 0.1])
    state = json_round_trip(gate.state_dict())
    assert set(state) == {"gate", "version", "stats"} and state["stats"]["total_steps"] == 1
    gate.close()
